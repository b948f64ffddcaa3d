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
``config/qsat.yaml`` against the nodes' parameter tables (no node is started).

For each node (``ipss_driver``, ``truth_sim``, ``sun_mag_attitude``; the tables are
``ipss_ros.nodes.<node>.PARAMETERS``, the one table each node declares from):

* the keys the file gives the node — its own block, plus the shared ``/**`` block for the
  nodes that declare those keys — are exactly the declared parameters. The ``/**`` block
  (the IPSS cell model) reaches every node, but only ``ipss_driver`` and ``truth_sim``
  declare its keys; rcl ignores overrides of undeclared parameters, so ``sun_mag_attitude``
  declares none of them and its own block alone must equal its table;
* every key is documented by the comment block right above it;
* every description carries a unit in brackets, the YAML values have the declared types
  and lie in the declared ranges, and the code defaults are the file's values;
* ``build_config`` of the node accepts the file and stops on each cross-field error,
  naming the key.

``ipss_driver`` keeps its stricter checks: a comment block shared by a run of keys must name
each of them, and the cell-model cross-field rules.
"""

from __future__ import annotations

import importlib
import math
import re
from types import ModuleType
from typing import Any

from conftest import REPO_ROOT
from ipss_ros.core.errors import ConfigError
from ipss_ros.params.cells import N_CELLS
from ipss_ros.params.driver import build_config, PARAMETERS
from ipss_ros.params.spec import ParamSpec
import numpy as np
import pytest
from rclpy.parameter import Parameter
from truth import node_parameters
import yaml

CONFIG = REPO_ROOT / 'config' / 'qsat.yaml'
SPECS = {spec.name: spec for spec in PARAMETERS}
NODES = ('ipss_driver', 'truth_sim', 'sun_mag_attitude')
#: The nodes that declare the shared ``/**`` keys (the cell model).
SHARED_BLOCK_NODES = ('ipss_driver', 'truth_sim')


def node_module(node: str) -> ModuleType:
    return importlib.import_module(f'ipss_ros.nodes.{node}')


def node_specs(node: str) -> dict[str, ParamSpec]:
    table: tuple[ParamSpec, ...] = node_module(node).PARAMETERS
    specs = {spec.name: spec for spec in table}
    assert len(specs) == len(table), f'{node}: a parameter is declared twice'
    return specs


def yaml_doc() -> dict[str, Any]:
    return yaml.safe_load(CONFIG.read_text(encoding='utf-8'))


def block_key(name: str) -> str:
    """
    Return the file's key of a node's block.

    (``/**/<node>``: any namespace), or ``/**`` itself.
    """
    return name if name == '/**' else '/**/' + name


def block(name: str) -> dict[str, Any]:
    return yaml_doc()[block_key(name)]['ros__parameters']


def given(node: str) -> dict[str, Any]:
    """
    Return what the file gives ``node`` that the node reads.

    Its own block, over ``/**`` if it declares those keys.
    """
    own = block(node)
    return {**block('/**'), **own} if node in SHARED_BLOCK_NODES else dict(own)


def yaml_params() -> dict[str, Any]:
    return node_parameters('ipss_driver', CONFIG)


def as_declared(values: dict[str, Any]) -> dict[str, Any]:
    """
    Return what the node reads.

    Rclpy leaves an array parameter given as YAML ``[]`` NOT_SET (None).
    """
    return {k: (None if v == [] else v) for k, v in values.items()}


def test_yaml_keys_equal_declared_parameters() -> None:
    assert len(SPECS) == len(PARAMETERS), 'a parameter is declared twice'
    assert set(yaml_params()) == set(SPECS)


@pytest.mark.parametrize('node', NODES)
def test_given_keys_equal_declared_parameters(node: str) -> None:
    specs = node_specs(node)
    assert set(given(node)) == set(specs), set(given(node)) ^ set(specs)
    # a node's own block does not repeat (and silently shadow) a shared key
    assert not set(block(node)) & set(block('/**'))


def test_shared_block_is_declared_by_exactly_the_cell_model_nodes() -> None:
    shared = set(block('/**'))
    assert shared
    for node in NODES:
        declared = set(node_specs(node))
        if node in SHARED_BLOCK_NODES:
            assert shared <= declared, f'{node} does not declare {shared - declared}'
        else:
            # rcl ignores the overrides of undeclared parameters: nothing of /** reaches this node
            assert not shared & declared, f'{node} declares shared keys {shared & declared}'


def documented_keys(block_name: str) -> dict[str, tuple[str, int]]:
    """
    Keys of one top-level block of qsat.yaml →.

    (the comment block above, position in its run).
    """
    lines = CONFIG.read_text(encoding='utf-8').splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(block_key(block_name) + ':'))
    key_re = re.compile(r'^(\s+)([a-z_][a-z0-9_]*):')
    keys = [
        m for m in map(key_re.match, lines[start + 1:]) if m and m.group(2) != 'ros__parameters'
    ]
    indent = len(keys[0].group(1))  # the parameters' indentation
    block: list[str] = []
    run: list[str] = []
    previous_was_comment = False
    documented: dict[str, tuple[str, int]] = {}
    for line in lines[start + 1:]:
        if line and not line[0].isspace():
            break  # next node's block
        m = key_re.match(line)
        if m and m.group(2) == 'ros__parameters':
            continue
        stripped = line.strip()
        if stripped.startswith('#') and len(line) - len(line.lstrip()) == indent:
            if not previous_was_comment:
                block, run = [], []
            block.append(stripped)
            previous_was_comment = True
            continue
        previous_was_comment = False
        if m and len(m.group(1)) == indent:
            documented[m.group(2)] = (' '.join(block), len(run))
            run.append(m.group(2))
    return documented


def test_every_key_has_a_comment() -> None:
    documented = {**documented_keys('/**'), **documented_keys('ipss_driver')}
    assert set(documented) == set(SPECS)
    for key, (comment, position) in documented.items():
        assert comment, f'{key} has no comment above it'
        if position > 0:
            assert key in comment, f'{key} shares a comment block that does not name it'


@pytest.mark.parametrize('node', NODES)
def test_every_key_of_every_node_has_a_comment(node: str) -> None:
    documented = documented_keys(node)
    if node in SHARED_BLOCK_NODES:
        documented = {**documented_keys('/**'), **documented}
    assert set(documented) == set(node_specs(node))
    for key, (comment, _) in documented.items():
        # a comment line of at least a few words, not a bare '#'
        assert (
            len(comment.lstrip('# ').split()) >= 3
        ), f'{node}.{key} has no comment above it: {comment!r}'


def _all_specs() -> list[tuple[str, ParamSpec]]:
    return [(node, spec) for node in NODES for spec in node_specs(node).values()]


def _ids(cases: list[tuple[str, ParamSpec]]) -> list[str]:
    return [f'{node}.{spec.name}' for node, spec in cases]


@pytest.mark.parametrize(('node', 'spec'), _all_specs(), ids=_ids(_all_specs()))
def test_description_names_a_unit(node: str, spec: ParamSpec) -> None:
    assert re.search(r'\[[^\]]+\]$', spec.description), f'{node}.{spec.name}: {spec.description!r}'


_KINDS = {
    Parameter.Type.DOUBLE: lambda v: type(v) is float,  # rclpy refuses an int for a DOUBLE
    Parameter.Type.INTEGER: lambda v: type(v) is int,
    Parameter.Type.BOOL: lambda v: type(v) is bool,
    Parameter.Type.STRING: lambda v: type(v) is str,
    Parameter.Type.DOUBLE_ARRAY: lambda v: isinstance(v, list)
    and all(type(x) is float for x in v),
    Parameter.Type.INTEGER_ARRAY: lambda v: isinstance(v, list) and all(type(x) is int for x in v),
    Parameter.Type.BOOL_ARRAY: lambda v: isinstance(v, list) and all(type(x) is bool for x in v),
    Parameter.Type.STRING_ARRAY: lambda v: isinstance(v, list) and all(type(x) is str for x in v),
}


@pytest.mark.parametrize('name', list(SPECS))
def test_yaml_value_has_declared_type_range_and_default(name: str) -> None:
    _check_value('ipss_driver', SPECS[name], yaml_params()[name])


@pytest.mark.parametrize(('node', 'spec'), _all_specs(), ids=_ids(_all_specs()))
def test_every_node_value_has_declared_type_range_and_default(node: str, spec: ParamSpec) -> None:
    _check_value(node, spec, given(node)[spec.name])


def _check_value(node: str, spec: ParamSpec, value: Any) -> None:
    name = f'{node}.{spec.name}'
    assert _KINDS[spec.type](value), f'{name}: {value!r} is not {spec.type.name}'
    if spec.value_range is not None:
        lo, hi = spec.value_range
        assert lo <= value <= hi, f'{name}: {value!r} outside [{lo}, {hi}]'
    if isinstance(spec.default, Parameter.Type):
        # declared by type only: an array whose YAML [] leaves it NOT_SET (e.g. "no faults")
        # or a value the file must supply (the cell normals)
        assert spec.type.name.endswith('_ARRAY'), name
    else:
        assert (
            spec.default == value
        ), f'{name}: code default {spec.default!r} != qsat.yaml {value!r}'


def test_build_config_accepts_qsat_yaml() -> None:
    cfg = build_config(as_declared(yaml_params()))
    assert cfg.estimator.cells.n_cells == N_CELLS and cfg.limits.n_cells == N_CELLS
    # no failed cells; only the albedo-culled ones are left out (test_albedo_culling_... below)
    assert cfg.disabled_cells == ()
    assert np.array_equal(np.flatnonzero(~cfg.estimator.enabled), cfg.culled_cells)
    p = yaml_params()
    assert math.isclose(
        cfg.estimator.cells.kelly_threshold_rad, math.radians(p['kelly_threshold_deg'])
    )
    assert math.isclose(cfg.estimator.max_incidence_rad, math.radians(p['max_incidence_deg']))
    assert cfg.estimator.method == p['method'] and cfg.frame_id == p['frame_id']
    assert cfg.enabled_min_cells >= 3
    # the albedo scale: fitted with its prior σ, or not at all (σ 0: the kernel's switch)
    assert p['albedo_fit_scale'] and cfg.estimator.albedo_scale_sigma == p['albedo_scale_sigma']
    off = build_config(as_declared({**p, 'albedo_fit_scale': False}))
    assert off.estimator.albedo_scale_sigma == 0.0


def test_truth_sim_build_config_accepts_qsat_yaml() -> None:
    from ipss_ros.params.truth_sim import build_sim_config

    p = given('truth_sim')
    cfg = build_sim_config(as_declared(p))
    assert (
        cfg.scenario.name == p['scenario'] and cfg.seed == p['seed'] and cfg.albedo is p['albedo']
    )
    assert cfg.cells.n_cells == N_CELLS and cfg.cell_faults == ()
    assert cfg.magnetometer.noise_t == p['magnetometer_noise_t']


def _attitude_values(**override: Any) -> dict[str, Any]:
    values = as_declared(given('sun_mag_attitude'))
    values.update(override)
    return values


def test_sun_mag_attitude_build_config_accepts_qsat_yaml() -> None:
    from ipss_ros.params.attitude import build_config as attitude_config

    p = given('sun_mag_attitude')
    cfg = attitude_config(_attitude_values())
    assert (
        cfg.estimator == p['estimator'] and cfg.magnetometer_noise_t == p['magnetometer_noise_t']
    )
    inertia = cfg.mekf.inertia
    assert np.array_equal(inertia.inertia_b_kg_m2, np.reshape(p['inertia_b_kg_m2'], (3, 3)))
    assert np.array_equal(inertia.wheel_axis_b, p['wheel_axis_b'])
    assert cfg.mekf.gate_nis == p['gate_nis'] and cfg.mekf.max_outage_s == p['max_outage_s']
    # the gate is the chi-square(2) 99.9 % quantile, -2 ln(1 - 0.999), to the file's 4 digits
    assert math.isclose(p['gate_nis'], -2.0 * math.log(1e-3), abs_tol=5e-3)


@pytest.mark.parametrize(
    ('override', 'key'),
    [
        ({'estimator': 'foo'}, 'estimator'),
        ({'inertia_b_kg_m2': [0.6349, 0.0, 0.0, 0.0, 0.7960, 0.0, 0.0, 0.0]}, 'inertia_b_kg_m2'),
        ({'inertia_b_kg_m2': None}, 'inertia_b_kg_m2'),
        ({'wheel_axis_b': [0.0, -2.0, 0.0]}, 'wheel_axis_b'),
        ({'wheel_axis_b': [0.0, 1.0]}, 'wheel_axis_b'),
        ({'init_epochs': 0}, 'init_epochs'),
        ({'init_epochs': 2.5}, 'init_epochs'),
        ({'init_window_s': 0.0}, 'init_window_s'),
    ],
)
def test_sun_mag_attitude_build_config_rejects(override: dict[str, Any], key: str) -> None:
    from ipss_ros.params.attitude import build_config as attitude_config

    with pytest.raises(ConfigError) as err:
        attitude_config(_attitude_values(**override))
    assert err.value.key == key


def _normals() -> np.ndarray:
    return np.asarray(yaml_params()['cell_normals'], dtype=float).reshape(N_CELLS, 3)


def _ring() -> list[float]:
    a = np.linspace(0.0, 2 * math.pi, N_CELLS, endpoint=False)
    return np.stack([np.cos(a), np.sin(a), np.zeros(N_CELLS)], axis=1).ravel().tolist()


def _non_unit() -> list[float]:
    n = _normals()
    n[5] *= 0.9
    return n.ravel().tolist()


@pytest.mark.parametrize(
    ('override', 'key'),
    [
        ({'cell_normals': None}, 'cell_normals'),
        ({'cell_normals': _normals().ravel().tolist()[:45]}, 'cell_normals'),
        ({'cell_normals': _non_unit()}, 'cell_normals'),
        ({'cell_normals': _ring()}, 'cell_normals'),  # coplanar: the poles see no cell
        ({'method': 'foo'}, 'method'),
        ({'weighting': 'cosine'}, 'weighting'),
        ({'disabled_cells': [16]}, 'disabled_cells'),
        ({'disabled_cells': [-1]}, 'disabled_cells'),
        ({'disabled_cells': [2, 2]}, 'disabled_cells'),
        ({'averaging_window': 0}, 'averaging_window'),
        ({'frame_id': ''}, 'frame_id'),
        ({'max_voltage_v': -0.1}, 'max_voltage_v'),
    ],
)
def test_build_config_rejects(override: dict[str, Any], key: str) -> None:
    values = as_declared(yaml_params())
    values.update(override)
    with pytest.raises(ConfigError) as err:
        build_config(values)
    assert err.value.key == key


def test_averaging_lowers_the_noise_of_the_estimator_input() -> None:
    values = as_declared(yaml_params())
    values['averaging_window'] = 4
    cfg = build_config(values)
    # the mean of 4 independent frames has half the 1σ noise of one frame
    assert math.isclose(cfg.estimator.voltage_noise_v, values['voltage_noise_v'] / 2.0)
    assert cfg.averaging_window == 4


def test_disabled_cells_reduce_coverage_but_start() -> None:
    values = as_declared(yaml_params())
    values['albedo_cull_angle_deg'] = 0.0  # count failed cells only
    values['disabled_cells'] = [0, 1, 6, 7, 13]  # the whole +Z cap
    cfg = build_config(values)
    assert (
        cfg.disabled_cells == (0, 1, 6, 7, 13)
        and int(np.sum(cfg.estimator.enabled)) == N_CELLS - 5
    )
    assert (
        cfg.enabled_min_cells < 3
    )  # the node logs a warning for this, it does not refuse to start


def test_albedo_culling_leaves_out_the_earth_facing_cells() -> None:
    # Independent expectation: the cells whose normal is within albedo_cull_angle_deg of
    # nadir_b, by the angle itself (arccos of the dot product), not the code's cosine test.
    # The fixed culling is opt-in (default 0, the attitude-aware handling replaced it): 70 deg
    # is the angle it shipped with.
    values = {**as_declared(yaml_params()), 'albedo_cull_angle_deg': 70.0}
    normals = _normals()
    angle = np.degrees(np.arccos(np.clip(normals @ np.asarray(values['nadir_b']), -1.0, 1.0)))
    expected = tuple(int(i) for i in np.flatnonzero(angle < values['albedo_cull_angle_deg']))
    cfg = build_config(values)
    assert cfg.culled_cells == expected and len(expected) > 0
    assert not cfg.estimator.enabled[list(expected)].any()
    assert cfg.estimator.enabled.sum() == N_CELLS - len(expected)
    # while sunlit at 500 km the sun is > 68 deg from nadir (the Earth's disc): nearly every such
    # direction still sees >= 3 of the remaining cells within 85 deg; the few that do not lie
    # just above the horizon (measured 99.98 %; the Table-4 runs see ~93 % availability in the
    # noon orbits, where the sun crosses the horizon twice an orbit)
    from ipss_ros.core.sun.layout import fibonacci_sphere

    dirs = fibonacci_sphere(20000)
    dirs = dirs[np.degrees(np.arccos(dirs @ np.asarray(values['nadir_b']))) > 68.0]
    lit = (dirs @ normals[cfg.estimator.enabled].T) > math.cos(math.radians(85.0))
    assert np.mean(lit.sum(axis=1) >= 3) > 0.999
    off = build_config({**values, 'albedo_cull_angle_deg': 0.0})
    assert off.culled_cells == () and off.estimator.enabled.all()
    with pytest.raises(ConfigError) as err:
        build_config({**values, 'nadir_b': [0.0, 0.0, 2.0]})
    assert err.value.key == 'nadir_b'
    with pytest.raises(ConfigError) as err:
        build_config({**values, 'albedo_cull_angle_deg': 170.0})
    assert err.value.key == 'albedo_cull_angle_deg'
