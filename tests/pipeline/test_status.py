"""The project's status: one list (docs/results/status.yaml), the same table in the README and docs/results.md."""

from __future__ import annotations

from pathlib import Path

import pytest

from tp_policy_node.pipeline.status import BEGIN, END, load_status, render_table, rendered_in, write_into
from tp_wam_bridge.config_io import ConfigError

ROOT = Path(__file__).resolve().parents[2]
STATUS = ROOT / "docs" / "results" / "status.yaml"


def test_the_readme_and_the_results_show_the_same_current_numbers():
    rows = load_status(STATUS)
    table = render_table(rows)
    for doc in (ROOT / "README.md", ROOT / "docs" / "results.md"):
        assert rendered_in(doc.read_text()) == table, f"{doc.name}: run python tools/status_table.py --write"
    # what does not work yet has its rows: the cameras-only policy, and the measurement over ROS
    assert any(r.observation == "cameras" and r.path == "lockstep" for r in rows)
    assert any(r.observation == "cameras" and r.path == "over ROS" for r in rows)
    assert any(r.path == "over ROS" and r.episodes for r in rows)
    assert "86/90 = 96 % (89-98 %)" in table  # a count with its Wilson interval, computed, not typed


def test_a_bad_row_is_refused_naming_it(tmp_path):
    good = STATUS.read_text()
    bad = tmp_path / "status.yaml"
    bad.write_text(good.replace("successes: 86, episodes: 90", "successes: 91, episodes: 90", 1))
    with pytest.raises(ConfigError, match=r"rows\[0\].*91 of 90"):
        load_status(bad)
    bad.write_text(good.replace('date: "2026-12-23"', 'date: "23.12.2026"', 1))
    with pytest.raises(ConfigError, match=r"rows\[0\].*YYYY-MM-DD"):
        load_status(bad)


def test_writing_replaces_only_the_block(tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text(f"intro\n\n{BEGIN}\nold\n{END}\n\noutro\n")
    rows = load_status(STATUS)[:2]
    assert write_into(doc, rows) and not write_into(doc, rows)
    text = doc.read_text()
    assert text.startswith("intro\n\n") and text.endswith("\n\noutro\n") and rendered_in(text) == render_table(rows)
    (tmp_path / "none.md").write_text("no block here\n")
    with pytest.raises(ConfigError, match="no status block"):
        write_into(tmp_path / "none.md", rows)
