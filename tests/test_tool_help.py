"""Every option of the tools a new user reaches for first says what it does in --help; --help exits 0."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def option_help(text: str) -> dict[str, str]:
    """Option flag -> its help text, parsed from argparse's --help output."""
    out: dict[str, str] = {}
    current = None
    for line in text.splitlines():
        m = re.match(r"^  (-\S.*?)(?:\s{2,}(.*))?$", line)
        if m:
            names = re.findall(r"(?:^|[\s,])(--?\w[\w-]*)", m.group(1))
            current = next((n for n in names if n.startswith("--")), names[0])
            out[current] = (m.group(2) or "").strip()
        elif current and line.startswith(" " * 8) and line.strip():
            out[current] = (out[current] + " " + line.strip()).strip()
        elif not line.strip():
            current = None
    return out


@pytest.mark.parametrize("tool,flags", [
    ("bench_convert.py", ["--bags", "--duration", "--workers", "--memory-durations", "--image-compression", "--keep"]),
    ("bench_policy.py", ["--preset", "--reps", "--warmup", "--threads", "--quick", "--compile"]),
    ("bench_train.py", ["--spec", "--batch", "--steps", "--threads"]),
    ("probe_keypoints.py", ["--ckpt", "--data", "--truth", "--folds", "--steps", "--hidden", "--json"]),
    ("offline_eval.py", ["--nfe", "--sampler", "--noise-scale", "--seed", "--device", "--ckpt", "--data", "--swap"]),
    ("convert_bags.py", ["--spec", "--on-gap", "--backward-stamps", "--hand-command-from"]),
    ("inspect_bag.py", ["--spec", "--on-gap", "--backward-stamps", "--hand-command-from", "--config"]),
    ("train.py", ["--resume", "--resume-or-start"]),
])
def test_every_listed_option_has_help_text(tool, flags):
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / tool), "--help"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    helps = option_help(proc.stdout)
    for flag in flags:
        assert flag in helps, f"{tool}: {flag} not in --help"
        assert len(helps[flag]) > 10, f"{tool}: {flag} has no help text ({helps[flag]!r})"


def test_option_help_parser_sees_a_missing_help_text():
    text = "options:\n  --bags BAGS\n  --duration DURATION  recorded length of each bag [s]\n"
    assert option_help(text) == {"--bags": "", "--duration": "recorded length of each bag [s]"}


def test_record_demo_help_exits_0_with_usage_and_no_arguments_is_an_error():
    run = [subprocess.run(["bash", str(ROOT / "tools" / "record_demo.sh"), *a], capture_output=True, text=True,
                          timeout=30) for a in (["--help"], ["-h"], [])]
    for proc in run[:2]:
        assert proc.returncode == 0 and "tools/record_demo.sh [--dry-run] NAME [SPEC]" in proc.stdout
    assert run[2].returncode == 2 and "NAME [SPEC]" in run[2].stderr
