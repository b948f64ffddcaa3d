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
Geomagnetic model error.

The part of the real field that IGRF does not have (truth only, numpy only).

The estimator's reference field is IGRF to degree 13 (:mod:`ipss_ros.core.world.magfield`).
At 500 km the real field differs from it by

* the **crustal and unmodelled internal field** (spherical-harmonic degrees above 13 and the
  coefficient errors): static in the Earth-fixed frame, correlated over hundreds to thousands
  of kilometres, ~10-20 nT of crustal anomaly and a few tens of nT of main-field model error
  (Thébault et al., "International Geomagnetic Reference Field: the 12th generation",
  Earth Planets Space 67, 2015; Olsen et al., "The CHAOS-4 geomagnetic field model",
  GJI 197, 2014: IGRF residuals of CHAMP/Swarm data);
* the **external fields** (magnetospheric ring current, ionospheric Sq and the auroral
  field-aligned currents): time-varying over minutes to hours, tens of nT at low latitude in
  quiet times and hundreds of nT in the auroral ovals (|magnetic latitude| ≳ 60°) and in storms
  (Olsen & Stolle, "Satellite geomagnetism", Annu. Rev. Earth Planet. Sci. 40, 2012; the
  residuals of Swarm data against a main-field model reach 100-500 nT at high latitude).

Neither is modelled by the filter. :class:`FieldModelError` draws one seeded realisation:

static part
    the gradient of a stationary Gaussian random potential fixed in ITRS, built from ``K``
    random Fourier features (Rahimi & Recht, NIPS 2007): ``V(x) = √(2/K) Σ_k sin(w_k·x + φ_k)``,
    ``w_k ~ N(0, I / L²)``, so that ``V`` has covariance ``exp(−|d|²/(2L²))`` and its gradient
    ``L ∇V`` has unit variance per axis. It is curl-free (a potential field) and correlated over
    ``L`` (the correlation length, default 1000 km: ~130 s along the track).
dynamic part
    a 3-axis first-order Gauss–Markov process ``ξ(t)`` (ITRS axes, correlation time ``τ``,
    exact discretisation) times a magnetic-latitude gain ``w(λ_m) ∝ 1 + (g − 1) sin⁴ λ_m``
    (``g`` = the gain at the magnetic pole over the magnetic equator; sin⁴ puts most of the rise
    poleward of 50°, the auroral ovals). ``w`` is normalised so that its mean square over a polar
    orbit (sin λ_m uniform in the argument of latitude) is 1.

``rms_t`` is the RMS of the error vector's magnitude: ``σ_static² = f rms²``,
``σ_dynamic² = (1 − f) rms²`` with ``f = static_fraction``. Magnetic latitude uses the centred
dipole of IGRF-13 at 2020.0 (north geomagnetic pole 80.65° N, 72.68° W); a fixed pole is
enough for a weighting.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from ipss_ros.core.errors import ConfigError
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: North geomagnetic (centred-dipole) pole of IGRF-13 at 2020.0: latitude, longitude [deg].
GEOMAGNETIC_NORTH_POLE_DEG = (80.65, -72.68)
#: Random Fourier features of the static part (the sample RMS is within ~5 % of the target at K =
#: 256).
N_FEATURES = 256


def _dipole_axis_e() -> FloatArray:
    lat, lon = np.radians(GEOMAGNETIC_NORTH_POLE_DEG)
    return np.array([math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)])


@dataclass(frozen=True)
class FieldErrorConfig:
    """
    Magnitude and correlation of the geomagnetic model error (module docstring).

    :param rms_t: RMS of the error magnitude [T] (issue target: 100-300 nT); 0 disables it.
    :param static_fraction: share of the variance in the static (Earth-fixed) part, 0…1.
    :param correlation_length_m: ``L`` of the static part [m] (> 0).
    :param time_constant_s: ``τ`` of the dynamic part [s] (> 0).
    :param high_latitude_gain: ``g``, dynamic amplitude at the magnetic pole over the equator (≥
        1).
    """

    rms_t: float = 0.0
    static_fraction: float = 0.5
    correlation_length_m: float = 1.0e6
    time_constant_s: float = 1800.0
    high_latitude_gain: float = 3.0

    def __post_init__(self) -> None:
        checks = {
            'rms_t': 0.0 <= self.rms_t < 1e-4,
            'static_fraction': 0.0 <= self.static_fraction <= 1.0,
            'correlation_length_m': self.correlation_length_m > 0.0,
            'time_constant_s': self.time_constant_s > 0.0,
            'high_latitude_gain': self.high_latitude_gain >= 1.0,
        }
        for key, ok in checks.items():
            value = float(getattr(self, key))
            if not (math.isfinite(value) and ok):
                raise ConfigError(key, f'out of range: {value}')
            object.__setattr__(self, key, value)

    @property
    def enabled(self) -> bool:
        """Return True when the error is non-zero."""
        return self.rms_t > 0.0


class FieldModelError:
    """
    One seeded realisation of the model error; :meth:`sample_e` must be called in time order.

    :param cfg: magnitudes.
    :param rng: the generator of this realisation (its own stream: the main simulation's
        draws stay unchanged).
    """

    def __init__(self, cfg: FieldErrorConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self._w = rng.normal(0.0, 1.0 / cfg.correlation_length_m, size=(N_FEATURES, 3))
        self._phase = rng.uniform(0.0, 2.0 * np.pi, size=N_FEATURES)
        self._sigma_static = math.sqrt(cfg.static_fraction) * cfg.rms_t / math.sqrt(3.0)
        self._sigma_dynamic = math.sqrt(1.0 - cfg.static_fraction) * cfg.rms_t / math.sqrt(3.0)
        g1 = cfg.high_latitude_gain - 1.0
        # mean of w² over sin λ = sin u, u uniform: E[sin⁴] = 3/8, E[sin⁸] = 35/128
        self._w_norm = 1.0 / math.sqrt(1.0 + 2.0 * g1 * 3.0 / 8.0 + g1 * g1 * 35.0 / 128.0)
        self._axis_e = _dipole_axis_e()
        self._rng = rng
        self._xi = rng.standard_normal(3)  # stationary start
        self._last_ns: int | None = None

    def static_e(self, r_e_m: ArrayLike) -> FloatArray:
        """``(N, 3)`` static part [T], ITRS axes, at Earth-fixed positions ``r_e_m`` [m]."""
        r = np.atleast_2d(np.asarray(r_e_m, dtype=float))
        arg = r @ self._w.T + self._phase  # (N, K)
        grad = (
            np.cos(arg) @ self._w * (math.sqrt(2.0 / N_FEATURES) * self.cfg.correlation_length_m)
        )
        return self._sigma_static * grad

    def latitude_gain(self, r_e_m: ArrayLike) -> FloatArray:
        """
        ``(N,)`` dynamic-part gain ``w(λ_m)``.

        (normalised to mean square 1 over a polar orbit).
        """
        r = np.atleast_2d(np.asarray(r_e_m, dtype=float))
        s = (r @ self._axis_e) / np.linalg.norm(r, axis=1)
        return self._w_norm * (1.0 + (self.cfg.high_latitude_gain - 1.0) * s**4)

    def sample_e(self, stamps_ns: ArrayLike, r_e_m: ArrayLike) -> FloatArray:
        """
        ``(N, 3)`` total error [T], ITRS axes, for consecutive stamps.

        (after those of the previous call).

        :raises ConfigError: stamps not increasing across calls.
        """
        st = np.atleast_1d(np.asarray(stamps_ns, dtype=np.int64))
        r = np.atleast_2d(np.asarray(r_e_m, dtype=float))
        xi = np.empty((st.size, 3))
        tau = self.cfg.time_constant_s
        for k, t in enumerate(st.tolist()):
            if self._last_ns is not None:
                dt = (t - self._last_ns) / 1e9
                if dt < 0.0:
                    raise ConfigError('stamp_ns', 'field error sampled out of time order')
                phi = math.exp(-dt / tau)
                self._xi = phi * self._xi + math.sqrt(1.0 - phi * phi) * self._rng.standard_normal(
                    3
                )
            self._last_ns = t
            xi[k] = self._xi
        dynamic = (self._sigma_dynamic * self.latitude_gain(r))[:, None] * xi
        return self.static_e(r) + dynamic


__all__ = ['GEOMAGNETIC_NORTH_POLE_DEG', 'FieldErrorConfig', 'FieldModelError']
