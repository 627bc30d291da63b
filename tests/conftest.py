"""Shared fixtures: the built-in cell specs, a rosbags Jazzy type store with tp_msgs, temp folders."""

from __future__ import annotations

import copy
import time

import pytest

from tp_wam_bridge.cell_spec import builtin_spec_path, load_cell_spec
from tp_wam_bridge.config_io import read_mapping


@pytest.fixture(scope="session")
def sim_spec():
    return load_cell_spec("cell_sim")


@pytest.fixture()
def sim_spec_dict():
    """The simulated cell spec as plain data, safe to mutate."""
    return copy.deepcopy(read_mapping(builtin_spec_path("cell_sim")))


@pytest.fixture(scope="session")
def typestore():
    from tp_wam_bridge.msgs.typestore import jazzy_typestore

    return jazzy_typestore()


def _wait_until(predicate, timeout_s: float = 10.0, period_s: float = 0.01) -> bool:
    """Poll `predicate` until it holds or `timeout_s` passes; returns its last value. Real-time tests wait for the
    work, never for a fixed time (the shared 2-core CI machines run a 500 Hz loop at a fraction of its rate now and
    then). The ROS tests use it too (tests/ros/conftest.py `waiter`)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not predicate():
        time.sleep(period_s)
    return bool(predicate())


@pytest.fixture(scope="session")
def wait_until():
    return _wait_until


# With pytest-xdist (`pytest -n auto --dist loadgroup`, what `make test` runs) each test file runs on one worker,
# so its module fixtures are built once; the files that share the quick main job (93 s) go to the same worker so
# it is built once too. Without xdist the markers do nothing.
SHARED_SESSION_FIXTURES = ("quick_run",)


@pytest.hookimpl(tryfirst=True)  # before xdist's own hook, which reads the groups
def pytest_collection_modifyitems(config, items):
    group_of_file: dict[str, str] = {}
    for item in items:
        path = item.nodeid.split("::", 1)[0]
        shared = [name for name in SHARED_SESSION_FIXTURES if name in getattr(item, "fixturenames", ())]
        if shared or path not in group_of_file:
            group_of_file[path] = shared[0] if shared else path
    for item in items:
        item.add_marker(pytest.mark.xdist_group(group_of_file[item.nodeid.split("::", 1)[0]]))
