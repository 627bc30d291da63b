"""Every recipe under docs/results still loads and plans: the commands in docs/results.md name these files, so a
renamed key, a removed spec or a default they relied on silently changing would make a documented number
unreproducible. Main job recipes go through tools/demo.py's own loader and plan their stages (which resolves
their cell spec); study recipes through tools/study.py's loader; cell spec files through load_cell_spec."""

from __future__ import annotations

import argparse
import functools
import importlib.util
from pathlib import Path

import pytest

from tp_policy_node.pipeline.main_job import MainJob
from tp_policy_node.pipeline.study import Study
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import read_mapping

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results"
RECIPES = sorted(p for p in RESULTS.rglob("*.yaml") if p.name != "status.yaml")


def _kind(data: dict) -> str:
    if "state" in data and "cameras" in data:
        return "cell spec"
    if "experiments" in data or "styles" in data:
        return "study"
    return "main job"


@functools.cache
def _tool(name: str):
    """tools/<name>.py as a module (loaded once): the recipes go through the tools' own loaders."""
    loader = importlib.util.spec_from_file_location(f"{name}_tool", ROOT / "tools" / f"{name}.py")
    module = importlib.util.module_from_spec(loader)
    loader.loader.exec_module(module)
    return module


def test_the_recipes_are_found():
    kinds = {_kind(read_mapping(p)) for p in RECIPES}
    assert len(RECIPES) >= 30 and kinds == {"cell spec", "study", "main job"}


@pytest.mark.parametrize("path", RECIPES, ids=[str(p.relative_to(RESULTS)) for p in RECIPES])
def test_every_recipe_loads_and_plans(path, tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)  # recipes name other files relative to the repository root, as the documented commands
    data = read_mapping(path)
    kind = _kind(data)
    if kind == "cell spec":
        spec = load_cell_spec(path)
        assert spec.name and spec.state
    elif kind == "study":
        config = _tool("study").load_config(str(path))
        assert config.experiments
        assert Study(config, tmp_path / "study", echo=lambda _m: None).graph.stages
    else:
        config = _tool("demo").load_config(argparse.Namespace(quick=False, config=str(path)))
        names = [job.name for job in MainJob(config, tmp_path / "job", echo=lambda _m: None).plan()]
        assert "demos" in names and any(n.startswith("train_") for n in names)
        assert any(n.startswith("eval_") for n in names)
