"""Params files read without rclpy: :func:`node_values` gives what a ROS params file gives one node; :data:`DEFAULT_PARAMS` is the shipped ``config/qsat.yaml``."""

from __future__ import annotations

from pathlib import Path
from typing import Any
import yaml
from ipss_ros.core.errors import ConfigError


#: The params file shipped with the package (repo-relative).
DEFAULT_PARAMS = Path(__file__).resolve().parents[2] / 'config' / 'qsat.yaml'


def node_values(params_file: Path | str, node: str) -> dict[str, Any]:
    """What a ROS params file gives ``node``: ``/**`` overlaid by the node's block; ``[]`` → None.

    :raises ConfigError: the file cannot be read or has no block for ``node``.
    """
    path = Path(params_file)
    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError('params_file', f'{path}: cannot read: {err}') from None
    if not isinstance(doc, dict) or not isinstance(doc.get(node), dict) or 'ros__parameters' not in doc[node]:
        raise ConfigError('params_file', f'{path}: no {node}: ros__parameters block')
    common = (doc.get('/**') or {}).get('ros__parameters') or {}
    values = {**common, **doc[node]['ros__parameters']}
    return {k: (None if v == [] else v) for k, v in values.items()}
