# Copyright 2026 The ipss_ros Authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
Seeded truth generator and an independent Cramér–Rao bound for the IPSS sun estimator.

Used by the unit tests (``test/test_core_*.py``) and the benchmarks (``bench/``), so that
both exercise the shipped configuration: parameters are read from the ``ipss_driver``
block of ``config/qsat.yaml`` with PyYAML.

Truth (paper eqs. 4–6 through the core cell model, then ``V = I · R_p``)
    random unit sun vectors (uniform on the sphere), per-cell temperatures uniform in
    −25…60 °C (independent per cell and sample: the hardest case for the eq.-5
    correction), currents from :func:`ipss_ros.core.sun.cell_model.photocurrent_a`, voltages
    with additive white Gaussian noise σ_V on every channel (Table 2: 5 mV).

Cramér–Rao bound
    For Gaussian current noise σ_I = σ_V / R_p the Fisher information of the parameters
    p = (α, β[, log k]) — two tangent-plane angles of the sun vector and, when the
    estimator estimates it, the log of the common irradiance scale — is
    ``F = Jᵀ J / σ_I²`` with ``J = ∂I/∂p`` over the cells the estimator can use (true
    current ≥ ``min_current_a``). ``J`` is a *central finite difference* of the forward
    model at the true sun vector; nothing of the estimator's own Jacobian is reused. The
    direction covariance bound is the 2×2 direction block of ``F⁻¹`` (the nuisance scale
    inflates it) and the angular RMS bound is √trace of that block.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ipss_ros.core.frames import angle_between_rad
from ipss_ros.core.sun.cell_model import CellParams, photocurrent_a
from ipss_ros.core.sun.estimator import EstimatorConfig
import numpy as np
from numpy.typing import NDArray
import yaml

FloatArray = NDArray[np.float64]

#: The shipped parameter file (repo-relative).
CONFIG_PATH = Path(__file__).resolve().parents[1] / 'config' / 'qsat.yaml'

#: Temperature range of the truth generator [°C] (issue 2: −25…60 °C).
TEMP_RANGE_C = (-25.0, 60.0)


def node_parameters(node: str, path: Path = CONFIG_PATH) -> dict[str, Any]:
    """
    Return what a params file gives node ``node``.

    The ``/**`` block and its own ``/**/<node>`` block (the two never share a key; test_config
    checks it).
    """
    with open(path, encoding='utf-8') as f:
        doc = yaml.safe_load(f)
    return {
        **doc.get('/**', {}).get('ros__parameters', {}),
        **doc['/**/' + node]['ros__parameters'],
    }


def driver_parameters(path: Path = CONFIG_PATH) -> dict[str, Any]:
    """Return the parameters ``config/qsat.yaml`` gives ``ipss_driver``, as a dict."""
    return node_parameters('ipss_driver', path)


def cell_params(params: dict[str, Any] | None = None, **overrides: Any) -> CellParams:
    """
    :class:`CellParams` from the driver parameters.

    (``overrides`` replace ``create`` keywords).
    """
    p = driver_parameters() if params is None else params
    kw: dict[str, Any] = {
        'normals_b': np.asarray(p['cell_normals'], dtype=float).reshape(-1, 3),
        'i_max_t0_a': p['i_max_t0_a'],
        'temp_coeff_a_per_c': p['temp_coeff_a_per_c'],
        't0_c': p['t0_c'],
        'kelly_a_a_per_rad': p['kelly_a_a_per_rad'],
        'kelly_threshold_rad': np.radians(p['kelly_threshold_deg']),
        'sense_resistance_ohm': p['sense_resistance_ohm'],
    }
    kw.update(overrides)
    return CellParams.create(**kw)


def estimator_config(
    params: dict[str, Any] | None = None, *, cells: CellParams | None = None, **overrides: Any
) -> EstimatorConfig:
    """:class:`EstimatorConfig` from the driver parameters; ``overrides`` replace fields."""
    p = driver_parameters() if params is None else params
    c = cell_params(p) if cells is None else cells
    enabled = np.ones(c.n_cells, dtype=bool)
    enabled[np.asarray(p['disabled_cells'], dtype=int)] = False
    kw: dict[str, Any] = {
        'cells': c,
        'method': p['method'],
        'weighting': p['weighting'],
        'max_incidence_rad': float(np.radians(p['max_incidence_deg'])),
        'min_current_a': float(p['min_current_a']),
        'enabled': enabled,
        'voltage_noise_v': float(p['voltage_noise_v']),
        'min_conditioning': float(p['min_conditioning']),
        'estimate_irradiance': bool(p['estimate_irradiance']),
    }
    kw.update(overrides)
    return EstimatorConfig(**kw)


def random_unit_vectors(rng: np.random.Generator, n: int) -> FloatArray:
    """``(n, 3)`` directions uniform on the unit sphere (normalised Gaussian triples)."""
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@dataclass(frozen=True)
class Truth:
    """
    A batch of synthetic IPSS samples.

    :ivar sun_b: ``(N, 3)`` true unit sun vectors, body frame.
    :ivar temp_c: ``(N, n)`` true (and reported) cell temperatures [°C].
    :ivar current_a: ``(N, n)`` true photocurrents [A] (eq. 6 × irradiance ratio).
    :ivar voltage_v: ``(N, n)`` measured sense voltages [V] (true + noise).
    :ivar irradiance_ratio: ``(N,)`` irradiance over the calibration irradiance.
    :ivar noise_v: 1σ voltage noise used [V].
    """

    sun_b: FloatArray
    temp_c: FloatArray
    current_a: FloatArray
    voltage_v: FloatArray
    irradiance_ratio: FloatArray
    noise_v: float


def forward_current_a(
    cells: CellParams,
    sun_b: FloatArray,
    temp_c: FloatArray,
    irradiance_ratio: FloatArray | float = 1.0,
) -> FloatArray:
    """Return True cell currents [A] for ``(N, 3)`` sun vectors (eq. 6 through the core model)."""
    k = np.broadcast_to(np.asarray(irradiance_ratio, dtype=float), (sun_b.shape[0],))
    return photocurrent_a(
        cells, cos_incidence=sun_b @ cells.normals_b.T, temp_c=temp_c, irradiance_ratio=k[:, None]
    )


def make_truth(
    cells: CellParams,
    *,
    n: int,
    seed: int,
    noise_v: float,
    sun_b: FloatArray | None = None,
    temp_c: FloatArray | float | None = None,
    temp_range_c: tuple[float, float] = TEMP_RANGE_C,
    irradiance_ratio: float = 1.0,
) -> Truth:
    """
    Seeded synthetic samples.

    :param n: number of samples (ignored shape-wise when ``sun_b`` is given).
    :param seed: seed of the numpy ``Generator`` (directions, temperatures, noise).
    :param noise_v: 1σ additive Gaussian voltage noise [V] (0 → ideal data).
    :param sun_b: fixed ``(N, 3)`` sun vectors instead of random ones.
    :param temp_c: fixed temperature (scalar or ``(N, n)``) instead of random ones.
    """
    rng = np.random.default_rng(seed)
    s = (
        random_unit_vectors(rng, n)
        if sun_b is None
        else np.atleast_2d(np.asarray(sun_b, dtype=float))
    )
    s = s / np.linalg.norm(s, axis=1, keepdims=True)
    shape = (s.shape[0], cells.n_cells)
    if temp_c is None:
        t = rng.uniform(temp_range_c[0], temp_range_c[1], size=shape)
    else:
        t = np.broadcast_to(np.asarray(temp_c, dtype=float), shape).copy()
    k = np.full(s.shape[0], float(irradiance_ratio))
    current = forward_current_a(cells, s, t, k)
    voltage = current * cells.sense_resistance_ohm + noise_v * rng.normal(size=shape)
    return Truth(
        sun_b=s,
        temp_c=t,
        current_a=current,
        voltage_v=voltage,
        irradiance_ratio=k,
        noise_v=float(noise_v),
    )


def angular_error_rad(est_b: FloatArray, true_b: FloatArray) -> FloatArray:
    """Angle between estimated and true vectors [rad] (atan2 form: exact near zero)."""
    return angle_between_rad(est_b, true_b)


# --- Cramér–Rao bound --------------------------------------------------------------------


def _tangent_frame(s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """
    Orthonormal tangent vectors of each unit ``s``.

    Gram–Schmidt of the least-aligned body axis.
    """
    axis = np.eye(3)[np.argmin(np.abs(s), axis=1)]
    u = axis - np.sum(axis * s, axis=1, keepdims=True) * s
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(s, u)


def crlb_direction_cov_rad2(
    cells: CellParams,
    *,
    sun_b: FloatArray,
    temp_c: FloatArray,
    noise_v: float,
    min_current_a: float,
    estimate_irradiance: bool,
    enabled: NDArray[np.bool_] | None = None,
    irradiance_ratio: FloatArray | float = 1.0,
    step_rad: float = 1e-6,
    albedo_current_a: FloatArray | None = None,
    albedo_scale: float = 1.0,
    albedo_scale_sigma: float = 0.0,
    full: bool = False,
) -> FloatArray:
    """
    Per-sample ``(N, 2, 2)`` CRLB covariance of the two tangent-plane angles [rad²].

    With ``albedo_current_a`` (``(N, n)`` the predicted albedo currents [A], scale 1; the truth
    adds ``albedo_scale`` times them to the direct ones) and ``albedo_scale_sigma`` > 0 the albedo
    scale ``a`` is a parameter too: its column ``∂I/∂a = I_albedo``, its prior
    ``N(1, albedo_scale_sigma²)`` adds ``1 / σ_a²`` to its information; the used cells are those
    whose total current reaches ``min_current_a``.
    ``full``: return the ``(N, p, p)`` covariance of every parameter (angles, ``log k``, ``a``).

    The forward model is differentiated by central differences of step ``step_rad``
    (truncation O(h²) ≈ 1e-12 relative, round-off ≈ 1e-16 · I / h ≈ 1e-11 A/rad against
    slopes ≈ 0.1 A/rad). Direction perturbation: ``s(α, β) = normalise(s + α u + β v)``,
    whose first derivatives at 0 are the tangent vectors. The scale parameter is
    ``log k``: ``∂I/∂log k = I``, differenced the same way. Cells with true current
    below ``min_current_a`` (or disabled) carry no information for the estimator and
    are left out. Samples with a singular information matrix get ``inf``.
    """
    s = np.atleast_2d(np.asarray(sun_b, dtype=float))
    n = s.shape[0]
    k = np.broadcast_to(np.asarray(irradiance_ratio, dtype=float), (n,)).astype(float)
    alb = None if albedo_current_a is None else np.asarray(albedo_current_a, dtype=float)
    total = forward_current_a(cells, s, temp_c, k) + (0.0 if alb is None else albedo_scale * alb)
    use = total >= min_current_a
    if enabled is not None:
        use &= np.asarray(enabled, dtype=bool)
    u, v = _tangent_frame(s)
    h = step_rad
    cols = []
    for d in (u, v):
        plus = s + h * d
        minus = s - h * d
        plus /= np.linalg.norm(plus, axis=1, keepdims=True)
        minus /= np.linalg.norm(minus, axis=1, keepdims=True)
        cols.append(
            (
                forward_current_a(cells, plus, temp_c, k)
                - forward_current_a(cells, minus, temp_c, k)
            )
            / (2 * h)
        )
    if estimate_irradiance:
        cols.append(
            (
                forward_current_a(cells, s, temp_c, k * np.exp(h))
                - forward_current_a(cells, s, temp_c, k * np.exp(-h))
            )
            / (2 * h)
        )
    fit_a = alb is not None and albedo_scale_sigma > 0.0
    if fit_a:
        cols.append(alb)
    jac = np.stack(cols, axis=2) * use[:, :, None]  # (N, n_cells, p)
    sigma_i = noise_v / cells.sense_resistance_ohm  # (n_cells,)
    jw = jac / sigma_i[None, :, None]
    fisher = np.einsum('nip,niq->npq', jw, jw)
    if fit_a:
        fisher[:, -1, -1] += 1.0 / albedo_scale_sigma**2
    p = fisher.shape[1] if full else 2
    out = np.full((n, p, p), np.inf)
    eig = np.linalg.eigvalsh(fisher)
    ok = eig[:, 0] > 1e-12 * eig[:, -1]
    out[ok] = np.linalg.inv(fisher[ok])[:, :p, :p]
    return out


def crlb_rms_rad(cov: FloatArray) -> FloatArray:
    """Per-sample angular RMS bound √trace(cov) [rad] of ``(N, 2, 2)`` covariances."""
    return np.sqrt(np.trace(cov, axis1=1, axis2=2))
