"""``config/qsat.yaml`` against the ``ipss_driver`` parameter table (no node is started).

* the keys of the ``ipss_driver`` block are exactly the declared parameters
  (:data:`ipss_ros.nodes.ipss_driver.PARAMETERS`, the one table the node declares from; the
  running node's parameter list is checked in ``test_ipss_driver_node.py``);
* every key is documented by the comment block right above it (a block shared by a run of
  keys must name each of them);
* every description carries a unit in brackets, the YAML values have the declared types
  and lie in the declared ranges, and the code defaults are the file's values;
* :func:`build_config` accepts the file and stops on each cross-field error, naming the key.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np
import pytest
from rclpy.parameter import Parameter
import yaml

from conftest import REPO_ROOT
from truth import node_parameters
from ipss_ros.core.errors import ConfigError
from ipss_ros.nodes.ipss_driver import N_CELLS, PARAMETERS, build_config

CONFIG = REPO_ROOT / 'config' / 'qsat.yaml'
SPECS = {spec.name: spec for spec in PARAMETERS}


def yaml_params() -> dict[str, Any]:
    return node_parameters('ipss_driver', CONFIG)


def as_declared(values: dict[str, Any]) -> dict[str, Any]:
    """What the node reads: rclpy leaves an array parameter given as YAML ``[]`` NOT_SET (None)."""
    return {k: (None if v == [] else v) for k, v in values.items()}


def test_yaml_keys_equal_declared_parameters() -> None:
    assert len(SPECS) == len(PARAMETERS), 'a parameter is declared twice'
    assert set(yaml_params()) == set(SPECS)


def documented_keys(block_name: str) -> dict[str, tuple[str, int]]:
    """Keys of one top-level block of qsat.yaml → (the comment block above, position in its run)."""
    lines = CONFIG.read_text(encoding='utf-8').splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(block_name + ':'))
    key_re = re.compile(r'^(\s+)([a-z_][a-z0-9_]*):')
    keys = [m for m in map(key_re.match, lines[start + 1:]) if m and m.group(2) != 'ros__parameters']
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


@pytest.mark.parametrize('name', list(SPECS))
def test_description_names_a_unit(name: str) -> None:
    assert re.search(r'\[[^\]]+\]$', SPECS[name].description), SPECS[name].description


@pytest.mark.parametrize('name', list(SPECS))
def test_yaml_value_has_declared_type_range_and_default(name: str) -> None:
    spec = SPECS[name]
    value = yaml_params()[name]
    kinds = {
        Parameter.Type.DOUBLE: lambda v: type(v) is float,  # rclpy refuses an int for a DOUBLE
        Parameter.Type.INTEGER: lambda v: type(v) is int,
        Parameter.Type.BOOL: lambda v: type(v) is bool,
        Parameter.Type.STRING: lambda v: type(v) is str,
        Parameter.Type.DOUBLE_ARRAY: lambda v: isinstance(v, list) and all(type(x) is float for x in v),
        Parameter.Type.INTEGER_ARRAY: lambda v: isinstance(v, list) and all(type(x) is int for x in v),
    }
    assert kinds[spec.type](value), f'{name}: {value!r} is not {spec.type.name}'
    if spec.value_range is not None:
        lo, hi = spec.value_range
        assert lo <= value <= hi
    if not isinstance(spec.default, Parameter.Type):
        assert spec.default == value, f'{name}: code default {spec.default!r} != qsat.yaml {value!r}'


def test_build_config_accepts_qsat_yaml() -> None:
    cfg = build_config(as_declared(yaml_params()))
    assert cfg.estimator.cells.n_cells == N_CELLS and cfg.limits.n_cells == N_CELLS
    assert cfg.disabled_cells == () and bool(np.all(cfg.estimator.enabled))
    p = yaml_params()
    assert math.isclose(cfg.estimator.cells.kelly_threshold_rad, math.radians(p['kelly_threshold_deg']))
    assert math.isclose(cfg.estimator.max_incidence_rad, math.radians(p['max_incidence_deg']))
    assert cfg.estimator.method == p['method'] and cfg.frame_id == p['frame_id']
    assert cfg.enabled_min_cells >= 3


def _normals() -> np.ndarray:
    return np.asarray(yaml_params()['cell_normals'], dtype=float).reshape(N_CELLS, 3)


def _ring() -> list[float]:
    a = np.linspace(0.0, 2 * math.pi, N_CELLS, endpoint=False)
    return np.stack([np.cos(a), np.sin(a), np.zeros(N_CELLS)], axis=1).ravel().tolist()


def _non_unit() -> list[float]:
    n = _normals()
    n[5] *= 0.9
    return n.ravel().tolist()


@pytest.mark.parametrize(('override', 'key'), [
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
])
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
    values['disabled_cells'] = [0, 1, 6, 7, 13]  # the whole +Z cap
    cfg = build_config(values)
    assert cfg.disabled_cells == (0, 1, 6, 7, 13) and int(np.sum(cfg.estimator.enabled)) == N_CELLS - 5
    assert cfg.enabled_min_cells < 3  # the node logs a warning for this, it does not refuse to start
