"""One `tools/demo.py --quick` run shared by the pipeline tests (the real tools, real bags, real training)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def run_tool(*args: str, timeout: float = 170.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "tools" / args[0]), *args[1:]], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="session")
def tool():
    """run_tool(name, *args): a tools/ script in a subprocess (CompletedProcess)."""
    return run_tool


@pytest.fixture(scope="session")
def quick_run(tmp_path_factory):
    """(output folder, completed process, wall seconds) of one quick main job."""
    out = tmp_path_factory.mktemp("main_job") / "quick"
    t0 = time.perf_counter()
    proc = run_tool("demo.py", "--quick", "--out", str(out), timeout=600.0)  # a hang guard, not a speed test
    wall = time.perf_counter() - t0
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, proc, wall
