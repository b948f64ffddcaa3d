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
One row of a node's parameter table (:class:`ParamSpec`).

Name, default or type, description with unit, range, read_only; rclpy enforces the range itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.parameter import Parameter


@dataclass(frozen=True)
class ParamSpec:
    """
    One row of a node's parameter table.

    :param name: parameter name.
    :param default: default value, or a :class:`rclpy.parameter.Parameter.Type` for a
        parameter without default (it stays NOT_SET unless the YAML / ``-p`` sets it; a YAML
        ``[]`` also leaves an array parameter NOT_SET).
    :param description: meaning and unit, e.g. ``'sense resistor R_p [ohm]'``.
    :param value_range: ``(from, to)`` inclusive bounds for a DOUBLE or INTEGER parameter
        (rclpy rejects values outside them before any callback runs), or ``None``.
    :param read_only: ``True`` for structural parameters (rclpy rejects runtime changes).
    :param constraints: free text for ``additional_constraints`` (e.g. allowed strings).
    """

    name: str
    default: Any
    description: str
    value_range: tuple[float, float] | None = None
    read_only: bool = False
    constraints: str = ''

    @property
    def type(self) -> Parameter.Type:  # noqa: A003 (the name of rclpy's descriptor field)
        """Return the static ROS parameter type, from ``default``."""
        if isinstance(self.default, Parameter.Type):
            return self.default
        return Parameter.Type.from_parameter_value(self.default)

    def descriptor(self) -> ParameterDescriptor:
        """Return the ``ParameterDescriptor`` rclpy enforces (range for DOUBLE / INTEGER only)."""
        desc = ParameterDescriptor(
            name=self.name,
            type=self.type.value,
            description=self.description,
            additional_constraints=self.constraints,
            read_only=self.read_only,
        )
        if self.value_range is not None:
            lo, hi = self.value_range
            if self.type is Parameter.Type.DOUBLE:
                desc.floating_point_range = [
                    FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)
                ]
            elif self.type is Parameter.Type.INTEGER:
                desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
            else:
                raise TypeError(
                    f'{self.name}: a range needs a DOUBLE or INTEGER parameter, not '
                    f'{self.type.name}'
                )
        return desc
