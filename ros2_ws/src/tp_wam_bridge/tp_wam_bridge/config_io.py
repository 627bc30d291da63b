"""Typed configuration: dataclasses loaded from YAML/JSON and validated at the edge.

Every configuration of the project (cell spec, training, evaluation, ...) is a frozen dataclass.
`from_dict` builds one from plain data and rejects unknown keys, missing keys and wrong types with a
`ConfigError` that names the dotted key path and the source file, so a typo in a YAML file is reported
as "cell_sim.yaml: windows.overlap: expected int, got str 'two'" instead of a bare KeyError later on.
`to_dict` is the inverse, used to save a configuration beside every artifact it produced.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import tempfile
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or inconsistent."""

    def __init__(self, key: str, message: str, source: str | None = None):
        self.key = key
        self.message = message
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{key or '<root>'}: {message}")

    def __reduce__(self):
        # Picklable with its own arguments, so it crosses process pools (multiprocessing) intact.
        return (type(self), (self.key, self.message, self.source))


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _describe(value: Any) -> str:
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{type(value).__name__} {text}"


def _convert(tp: Any, value: Any, key: str, source: str | None) -> Any:
    """Check `value` against the annotation `tp` and convert containers (list -> tuple, dict -> dataclass)."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)

    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        if len(options) == 1:  # X | None: X's own error names what is wrong inside it
            return _convert(options[0], value, key, source)
        errors = []
        for option in args:
            if option is type(None):
                continue
            try:
                return _convert(option, value, key, source)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(key, f"expected {_type_name(tp)}, got {_describe(value)}", source)
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(key, f"expected one of {list(args)}, got {_describe(value)}", source)
        return value
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, key=key, source=source)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(key, f"expected a list, got {_describe(value)}", source)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(key, f"expected {len(args)} items, got {len(value)}", source)
            items = [_convert(a, v, f"{key}[{i}]", source) for i, (a, v) in enumerate(zip(args, value))]
        else:
            item_tp = args[0] if args else Any
            items = [_convert(item_tp, v, f"{key}[{i}]", source) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(key, f"expected a mapping, got {_describe(value)}", source)
        ktp, vtp = args if args else (Any, Any)
        return {
            _convert(ktp, k, f"{key}.<key>", source): _convert(vtp, v, f"{key}.{k}", source)
            for k, v in value.items()
        }
    if tp is float:
        # YAML writes 10 for 10.0; accept ints, never bools or strings.
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(key, f"expected float, got {_describe(value)}", source)
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"expected int, got {_describe(value)}", source)
        return value
    if tp in (str, bool):
        if not isinstance(value, tp):
            raise ConfigError(key, f"expected {tp.__name__}, got {_describe(value)}", source)
        return value
    if isinstance(tp, type):
        if not isinstance(value, tp):
            raise ConfigError(key, f"expected {tp.__name__}, got {_describe(value)}", source)
        return value
    raise TypeError(f"unsupported annotation {tp!r} at {key}")


def from_dict(cls: type[T], data: Any, key: str = "", source: str | None = None) -> T:
    """Build dataclass `cls` from a mapping, checking keys and types recursively.

    Fields with defaults may be omitted; unknown keys are an error. After construction the dataclass's
    own `validate()` method (if any) runs, and a ValueError it raises is re-raised as ConfigError
    under this key.
    """
    if not isinstance(data, dict):
        raise ConfigError(key, f"expected a mapping for {cls.__name__}, got {_describe(data)}", source)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        prefix = f"{key}." if key else ""
        raise ConfigError(
            f"{prefix}{unknown[0]}",
            f"unknown key (known keys of {cls.__name__}: {', '.join(sorted(fields))})",
            source,
        )
    kwargs = {}
    for name, field in fields.items():
        sub = f"{key}.{name}" if key else name
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], sub, source)
        elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            raise ConfigError(sub, "missing required key", source)
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        try:
            validate()
        except ConfigError as exc:
            # Keys raised by validate() are relative to this dataclass: prefix them with its path.
            sub = f"{key}.{exc.key}" if key and exc.key else (exc.key or key)
            raise ConfigError(sub, exc.message, exc.source or source) from None
        except ValueError as exc:
            raise ConfigError(key, str(exc), source) from None
    return obj


def to_dict(obj: Any) -> Any:
    """Plain-data form of a (nested) dataclass: tuples become lists, suitable for YAML and JSON."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


class ConfigLoader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2's floats: YAML 1.1 (PyYAML) needs a dot before the exponent and reads
    `3e-4` or `1e3` as strings, which a config's float fields would then refuse."""


ConfigLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def parse_yaml(text: str):
    """YAML text -> Python data (safe: no objects are built), with YAML 1.2's exponent floats (ConfigLoader)."""
    return yaml.load(text, Loader=ConfigLoader)  # noqa: S506 - ConfigLoader is a SafeLoader


def read_mapping(path: str | os.PathLike) -> dict:
    """Read a YAML (or JSON, a subset of YAML) file into a mapping, with the file named in any error."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError("", f"cannot read file: {exc.strerror}", str(path)) from None
    try:
        data = parse_yaml(text)
    except yaml.YAMLError as exc:
        raise ConfigError("", f"not valid YAML: {exc}", str(path)) from None
    if not isinstance(data, dict):
        raise ConfigError("", f"expected a mapping at the top level, got {_describe(data)}", str(path))
    return data


def load_yaml(cls: type[T], path: str | os.PathLike) -> T:
    """Load and validate dataclass `cls` from a YAML file."""
    return from_dict(cls, read_mapping(path), source=str(path))


def default_permissions(path: str | os.PathLike) -> None:
    """Give a file or folder made by mkstemp/mkdtemp (0600/0700) the usual umask-based permissions.

    Temporary files are private while they are written; once moved into place, an artifact (dataset,
    checkpoint, report) must be readable like any other file the user creates.
    """
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, (0o777 if os.path.isdir(path) else 0o666) & ~mask)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write a text file through a temporary file in the same folder and rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        default_permissions(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_yaml(obj: Any, path: str | os.PathLike) -> None:
    """Save a dataclass (or plain data) as YAML, atomically."""
    atomic_write_text(path, yaml.safe_dump(to_dict(obj), sort_keys=False))


def save_json(obj: Any, path: str | os.PathLike) -> None:
    """Save a dataclass (or plain data) as JSON, atomically."""
    atomic_write_text(path, json.dumps(to_dict(obj), indent=2) + "\n")
