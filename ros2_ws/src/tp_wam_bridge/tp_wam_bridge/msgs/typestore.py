"""Register tp_msgs into a rosbags ROS 2 Jazzy type store, straight from the .msg/.srv files.

There is one source of truth for the interfaces: `ros2_ws/src/tp_msgs/{msg,srv}`. This module finds that
folder (explicit argument, `$TP_MSGS_DIR`, an installed ROS workspace through `$AMENT_PREFIX_PATH`, or the
source tree this package sits in) and parses the files with rosbags, so bags written and read here carry
exactly the definitions colcon builds on a ROS machine.

Services are registered the way rosidl names them: `tp_msgs/srv/SetMode_Request` and `_Response`.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

PACKAGE = "tp_msgs"


class InterfaceError(RuntimeError):
    """The tp_msgs definitions cannot be found or parsed."""


def _candidates() -> list[Path]:
    found = []
    env = os.environ.get("TP_MSGS_DIR")
    if env:
        found.append(Path(env))
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            found.append(Path(prefix) / "share" / PACKAGE)
    # Source checkout: ros2_ws/src/tp_wam_bridge/tp_wam_bridge/msgs/typestore.py -> ros2_ws/src/tp_msgs
    here = Path(__file__).resolve()
    found.append(here.parents[3] / PACKAGE)
    return found


def find_tp_msgs_dir(explicit: str | os.PathLike | None = None) -> Path:
    """The tp_msgs package folder holding msg/ and srv/."""
    candidates = [Path(explicit)] if explicit else _candidates()
    for cand in candidates:
        if (cand / "msg").is_dir():
            return cand
    tried = ", ".join(str(c) for c in candidates)
    raise InterfaceError(f"cannot find the tp_msgs interface files (msg/ folder); looked in: {tried}")


def parse_tp_msgs(root: str | os.PathLike | None = None) -> dict:
    """Parse every tp_msgs .msg and .srv file into a rosbags typesdict."""
    root = find_tp_msgs_dir(root)
    types: dict = {}
    for path in sorted((root / "msg").glob("*.msg")):
        name = f"{PACKAGE}/msg/{path.stem}"
        try:
            types.update(get_types_from_msg(path.read_text(), name))
        except Exception as exc:  # rosbags raises its own TypesysError subclasses
            raise InterfaceError(f"{path}: cannot parse message definition: {exc}") from exc
    for path in sorted((root / "srv").glob("*.srv")) if (root / "srv").is_dir() else []:
        request, response = _split_service(path)
        base = f"{PACKAGE}/srv/{path.stem}"
        for suffix, text in (("Request", request), ("Response", response)):
            try:
                parsed = get_types_from_msg(text, f"{base}_{suffix}")
            except Exception as exc:
                raise InterfaceError(f"{path}: cannot parse the {suffix.lower()} part: {exc}") from exc
            # rosbags only knows msg/ and action/ namespaces and files the part under srv/msg/: undo that.
            types.update({k.replace("/srv/msg/", "/srv/"): v for k, v in parsed.items()})
        # The service-introspection event type Jazzy records in bags (ros2 bag record --services).
        types[f"{base}_Event"] = _service_event_def(base)
    if not types:
        raise InterfaceError(f"{root}: no .msg files found")
    return types


def _service_event_def(base: str):
    """Field definitions of <srv>_Event: info + bounded sequences (<= 1) of request and response."""
    parsed = get_types_from_msg(
        "service_msgs/ServiceEventInfo info\nstd_msgs/Empty[<=1] request\nstd_msgs/Empty[<=1] response\n",
        f"{base}_Event",
    )
    (consts, fields), = parsed.values()
    info, request, response = fields
    (kind, ((name_kind, _), bound)) = request[1]
    return consts, [
        info,
        ("request", (kind, ((name_kind, f"{base}_Request"), bound))),
        ("response", (kind, ((name_kind, f"{base}_Response"), bound))),
    ]


def _split_service(path: Path) -> tuple[str, str]:
    lines = path.read_text().splitlines()
    seps = [i for i, line in enumerate(lines) if line.strip() == "---"]
    if len(seps) != 1:
        raise InterfaceError(f"{path}: a service needs exactly one '---' separator line, found {len(seps)}")
    i = seps[0]
    return "\n".join(lines[:i]) + "\n", "\n".join(lines[i + 1 :]) + "\n"


def register_tp_msgs(store: Typestore, root: str | os.PathLike | None = None) -> Typestore:
    """Add tp_msgs to an existing rosbags type store (returns the same store)."""
    store.register(parse_tp_msgs(root))
    return store


@lru_cache(maxsize=4)
def jazzy_typestore(root: str | None = None) -> Typestore:
    """A ROS 2 Jazzy type store with tp_msgs registered (cached; treat as read-only)."""
    return register_tp_msgs(get_typestore(Stores.ROS2_JAZZY), root)
