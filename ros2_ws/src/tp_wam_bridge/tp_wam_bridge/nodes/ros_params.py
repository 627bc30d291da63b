"""Declare a parameter dataclass as ROS parameters (descriptors, ranges) and validate changes in the core.

Descriptors follow rcl_interfaces/ParameterDescriptor: description, additional_constraints, read_only,
and an IntegerRange / FloatingPointRange (step 0 = continuous) where both bounds are known. The core's
`check_value` / `apply_updates` decide whether a value is accepted; rclpy only enforces types.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult

from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.serve.params import ParamSpec, param_specs


def descriptor_for(spec: ParamSpec) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(
        description=spec.description,
        additional_constraints=spec.constraints,
        read_only=spec.read_only,
    )
    if spec.min_value is not None and spec.max_value is not None:
        if spec.type == "int":
            descriptor.integer_range = [
                IntegerRange(from_value=int(spec.min_value), to_value=int(spec.max_value), step=0)
            ]
        elif spec.type == "float":
            descriptor.floating_point_range = [
                FloatingPointRange(from_value=float(spec.min_value), to_value=float(spec.max_value), step=0.0)
            ]
    return descriptor


def declare_params(node, params_cls: type, defaults: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Declare every parameter of `params_cls` on `node`; returns {name: effective value}.

    `defaults` replaces the dataclass defaults (e.g. topic names from the cell spec); values given on the
    command line or in a parameter file still win, as always in ROS.
    """
    values = {}
    for spec in param_specs(params_cls):
        default = spec.default if defaults is None else defaults.get(spec.name, spec.default)
        values[spec.name] = node.declare_parameter(spec.name, default, descriptor_for(spec)).value
    return values


def current_values(node, params_cls: type) -> dict[str, Any]:
    return {spec.name: node.get_parameter(spec.name).value for spec in param_specs(params_cls)}


def on_set_validator(node, apply: Callable[[dict[str, Any]], object], logger=None) -> None:
    """Register a set-parameters callback that accepts a change only if `apply(updates)` does not raise.

    `apply` is the node's core function (usually wrapping serve.params.apply_updates) and performs the
    change when it returns; a ConfigError or ValueError becomes the refusal reason shown by `ros2 param set`.
    """

    def callback(parameters) -> SetParametersResult:
        updates = {p.name: p.value for p in parameters}
        try:
            apply(updates)
        except (ConfigError, ValueError) as exc:
            if logger is not None:
                logger.warning(f"parameter change refused: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(callback)
