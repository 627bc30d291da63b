"""What a result was produced on: CPU, cores, load, library versions, the repository commit."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

# The checkout this module runs from (an editable install); git_commit() reports None elsewhere.
REPO_ROOT = Path(__file__).resolve().parents[5]


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def git_commit(root: Path = REPO_ROOT) -> dict:
    def run(*args):
        try:
            out = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    commit = run("rev-parse", "HEAD")
    dirty = run("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": bool(dirty) if dirty is not None else None}


def versions() -> dict:
    """Installed distribution versions of the libraries a result depends on (missing ones left out)."""
    out = {"python": sys.version.split()[0]}
    for dist in ("torch", "numpy", "opencv-python-headless", "opencv-python", "pin", "ruckig", "rosbags", "h5py",
                 "tp_policy_node", "tp_wam_bridge"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            continue
    return out


def machine_info() -> dict:
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "load_average": load_average(),
        "platform": platform.platform(),
        "versions": versions(),
        "git": git_commit(),
    }
