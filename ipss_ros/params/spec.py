"""One row of a node's parameter table (:class:`ParamSpec`): name, default or type, description with unit, range, read_only; rclpy enforces the range itself."""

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
    def type(self) -> Parameter.Type:
        """The parameter's static type (from ``default``)."""
        if isinstance(self.default, Parameter.Type):
            return self.default
        return Parameter.Type.from_parameter_value(self.default)

    def descriptor(self) -> ParameterDescriptor:
        """The ``ParameterDescriptor`` rclpy enforces (range for DOUBLE / INTEGER only)."""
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
                    f'{self.name}: a range needs a DOUBLE or INTEGER parameter, not {self.type.name}'
                )
        return desc
