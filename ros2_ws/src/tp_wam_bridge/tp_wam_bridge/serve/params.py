"""Node parameters as frozen dataclasses: declared in ROS from the dataclass, validated here.

A node's parameters are one frozen dataclass whose fields carry their ROS description and constraints
(`param(default, description, min=, max=, dynamic=)`). Nested dataclasses become dotted ROS parameter
names (`udp.server_port`), the way `ros2 param` and YAML parameter files nest them. The rclpy adapter
(`tp_wam_bridge.nodes.ros_params`) declares every `ParamSpec` with a ParameterDescriptor and calls back
into `check_value` / `params_from_values` / `apply_updates` here, so every decision about a parameter
value is made (and tested) without ROS.

ROS parameters cannot be null and cannot declare an empty list without a type, so parameters here use
sentinels ('' or 0, documented per field) instead of None, and list parameters need a non-empty default.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

from tp_wam_bridge.config_io import ConfigError, from_dict, to_dict

T = TypeVar("T")
ParamType = Literal["bool", "int", "float", "str", "bool[]", "int[]", "float[]", "str[]"]
_SCALARS = {bool: "bool", int: "int", float: "float", str: "str"}


@dataclass(frozen=True)
class ParamMeta:
    description: str
    min_value: float | None = None
    max_value: float | None = None
    dynamic: bool = False  # may change while the node runs (otherwise only before configure/start)
    read_only: bool = False  # ROS refuses any change after declaration


def param(
    default: Any,
    description: str,
    *,
    min: float | None = None,  # noqa: A002 - reads naturally at the call site
    max: float | None = None,  # noqa: A002
    dynamic: bool = False,
    read_only: bool = False,
) -> Any:
    """A dataclass field that is also a ROS parameter."""
    meta = ParamMeta(description, min, max, dynamic, read_only)
    return dataclasses.field(default=default, metadata={"param": meta})


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter: what the adapter declares and what `check_value` enforces."""

    name: str  # dotted ROS name
    type: ParamType
    default: Any
    description: str
    choices: tuple = ()
    min_value: float | None = None
    max_value: float | None = None
    dynamic: bool = False
    read_only: bool = False

    @property
    def constraints(self) -> str:
        """Human-readable constraints (ParameterDescriptor.additional_constraints)."""
        parts = []
        if self.choices:
            parts.append("one of " + ", ".join(repr(c) for c in self.choices))
        if self.min_value is not None:
            parts.append(f">= {self.min_value}")
        if self.max_value is not None:
            parts.append(f"<= {self.max_value}")
        if not self.dynamic and not self.read_only:
            parts.append("fixed while the node runs")
        return "; ".join(parts)


def param_specs(cls: type, prefix: str = "") -> tuple[ParamSpec, ...]:
    """The ROS parameters of a parameter dataclass, nested dataclasses flattened to dotted names."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    hints = typing.get_type_hints(cls)
    specs: list[ParamSpec] = []
    for f in dataclasses.fields(cls):
        name = prefix + f.name
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            specs.extend(param_specs(tp, name + "."))
            continue
        meta = f.metadata.get("param")
        if meta is None:
            raise TypeError(f"{cls.__name__}.{f.name}: parameter fields are declared with param(...)")
        ptype, choices = _param_type(tp, name)
        default = f.default
        if ptype.endswith("[]"):
            if not default:
                raise TypeError(f"{name}: a list parameter needs a non-empty default (ROS infers its type from it)")
            default = list(default)
        specs.append(
            ParamSpec(
                name=name,
                type=ptype,
                default=default,
                description=meta.description,
                choices=choices,
                min_value=meta.min_value,
                max_value=meta.max_value,
                dynamic=meta.dynamic,
                read_only=meta.read_only,
            )
        )
    return tuple(specs)


def _param_type(tp: Any, name: str) -> tuple[ParamType, tuple]:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Literal:
        kinds = {type(a) for a in args}
        if len(kinds) != 1 or next(iter(kinds)) not in _SCALARS:
            raise TypeError(f"{name}: Literal choices must share one scalar type, got {args}")
        return _SCALARS[next(iter(kinds))], tuple(args)  # type: ignore[return-value]
    if tp in _SCALARS:
        return _SCALARS[tp], ()  # type: ignore[return-value]
    if origin in (tuple, list) and args and args[0] in _SCALARS:
        return f"{_SCALARS[args[0]]}[]", ()  # type: ignore[return-value]
    raise TypeError(f"{name}: type {tp!r} cannot be a ROS parameter (bool, int, float, str, Literal, tuple of them)")


def check_value(spec: ParamSpec, value: Any) -> str | None:
    """Why `value` is not acceptable for `spec` (None when it is). Types are ROS's job, ranges ours."""
    if spec.choices and value not in spec.choices:
        return f"parameter {spec.name!r}: {value!r} is not one of {list(spec.choices)}"
    values = value if isinstance(value, (list, tuple)) else [value]
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        if v != v:  # NaN
            return f"parameter {spec.name!r}: NaN is not a valid value"
        if spec.min_value is not None and v < spec.min_value:
            return f"parameter {spec.name!r}: {v} is below the minimum {spec.min_value}"
        if spec.max_value is not None and v > spec.max_value:
            return f"parameter {spec.name!r}: {v} is above the maximum {spec.max_value}"
    return None


def unflatten(values: Mapping[str, Any]) -> dict:
    """{'a.b': 1, 'c': 2} -> {'a': {'b': 1}, 'c': 2}."""
    out: dict = {}
    for key, value in values.items():
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(key, f"{p!r} is both a parameter and a parameter group")
        node[leaf] = value
    return out


def flatten(params: Any, prefix: str = "") -> dict[str, Any]:
    """A parameter dataclass -> {dotted name: ROS value} (tuples become lists)."""
    return flatten_dict(to_dict(params), prefix)


def flatten_dict(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, Mapping):
            out.update(flatten_dict(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


def params_from_values(cls: type[T], values: Mapping[str, Any], source: str | None = None) -> T:
    """Build and validate the parameter dataclass from {dotted name: value}.

    Names not belonging to `cls` are ignored (a node also carries use_sim_time, QoS overrides, ...).
    Every problem is a ConfigError naming the parameter.
    """
    specs = {s.name: s for s in param_specs(cls)}
    mine = {k: v for k, v in values.items() if k in specs}
    for name, value in mine.items():
        reason = check_value(specs[name], value)
        if reason:
            raise ConfigError(name, reason.split(": ", 1)[1], source)
    return from_dict(cls, unflatten(mine), source=source)


def apply_updates(current: T, updates: Mapping[str, Any], running: bool) -> T:
    """The parameters after a `ros2 param set`: checked, with non-dynamic ones refused while running."""
    specs = {s.name: s for s in param_specs(type(current))}
    for name, value in updates.items():
        spec = specs.get(name)
        if spec is None:
            continue
        if running and not spec.dynamic:
            raise ConfigError(name, "cannot change while the node runs (deactivate or restart the node first)")
        reason = check_value(spec, value)
        if reason:
            raise ConfigError(name, reason.split(": ", 1)[1])
    merged = flatten(current)
    merged.update({k: v for k, v in updates.items() if k in specs})
    return params_from_values(type(current), merged)
