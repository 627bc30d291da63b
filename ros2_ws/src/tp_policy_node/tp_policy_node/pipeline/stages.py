"""Resumable stages: an artifact counts as finished only when its completion marker says so.

Every stage of the main job (demos, dataset, one training run, one evaluation) writes its artifact first (each
artifact is itself written atomically: bag folders renamed into place, the dataset and checkpoints moved into
place by their writers, JSON through a temporary file), then its marker `<root>/stages/<name>.json`, atomically
and last. The marker records a fingerprint of everything the stage depends on (its settings and the markers
of the stages it reads), the artifact's path and size, and timings. On a re-run:
- marker present, same fingerprint, artifact intact: the stage is skipped;
- no marker (interrupted): the stage runs again, its half-written output is never read (a training run
  resumes from its newest complete checkpoint, which checkpoints are by construction);
- marker present but the settings changed: the stage is redone (and the stages after it, whose fingerprints
  include this one's);
- marker present but the artifact is missing or differs from what the stage wrote: a `PipelineError` naming
  the file and what to do, never a silent use of a modified file.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tp_wam_bridge.config_io import save_json


class PipelineError(RuntimeError):
    """A stage cannot run or its artifact cannot be trusted; the message says which and what to do."""


def fingerprint(*parts: Any) -> str:
    """A short stable hash of JSON-able parts (settings, upstream fingerprints)."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# Caches a checkpoint gains after its training stage finished and that are rebuilt from its weights when they
# change: `<checkpoint>/export/`, the int8 graphs tools/evaluate.py, the policy node and tools/export_policy.py
# build at load (policy/export.py). Not part of what the stage wrote, so not part of its digest: a user who
# evaluates the main job's checkpoint with the default backend must not make the next run refuse its training.
DERIVED_DIRS = ("export",)


def _derived(rel: Path, root: Path) -> bool:
    """A file under a DERIVED_DIRS folder that sits beside a checkpoint's policy.json."""
    parts = rel.parts
    return any(part in DERIVED_DIRS and (root.joinpath(*parts[:i]) / "policy.json").is_file()
               for i, part in enumerate(parts[:-1]))


def file_digest(path: Path, content: bool = True) -> dict:
    """Size and sha256 of a file, or of every file under a folder (names included; checkpoints' derived caches,
    DERIVED_DIRS, left out). content=False hashes names and sizes only (folders of large bags: a changed,
    truncated or missing file still changes the digest)."""
    h = hashlib.sha256()
    size = 0
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*")
                                                 if p.is_file() and not _derived(p.relative_to(path), path))
    for f in files:
        if path.is_dir():
            h.update(str(f.relative_to(path)).encode())
        n = f.stat().st_size
        if content:
            with open(f, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
        else:
            h.update(str(n).encode())
        size += n
    return {"bytes": size, "sha256": h.hexdigest(), "files": len(files), "content": content}


@dataclass(frozen=True)
class Marker:
    name: str
    fingerprint: str
    artifact: str
    digest: dict | None
    info: dict

    @classmethod
    def read(cls, path: Path) -> "Marker | None":
        try:
            d = json.loads(path.read_text())
            return cls(d["name"], d["fingerprint"], d["artifact"], d.get("digest"), d.get("info", {}))
        except (OSError, json.JSONDecodeError, KeyError, TypeError):
            return None  # unreadable marker = not finished


class StageStore:
    """Completion markers of one pipeline output folder."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self.dir = self.root / "stages"

    def marker_path(self, name: str) -> Path:
        return self.dir / f"{name}.json"

    def marker(self, name: str) -> Marker | None:
        return Marker.read(self.marker_path(name))

    def artifact_path(self, marker: Marker) -> Path:
        """Artifacts inside the output folder are recorded relative to it (the folder may be moved)."""
        p = Path(marker.artifact)
        return p if p.is_absolute() else self.root / p

    def _record_path(self, artifact: Path) -> str:
        try:
            return str(Path(artifact).resolve().relative_to(self.root.resolve()))
        except ValueError:
            return str(Path(artifact).resolve())

    def status(self, name: str, fp: str, verify: bool = True) -> str:
        """'done', 'todo' (never finished) or 'stale' (finished with other settings); raises PipelineError if the
        marked artifact is missing or was modified."""
        m = self.marker(name)
        if m is None:
            return "todo"
        if m.fingerprint != fp:
            return "stale"
        artifact = self.artifact_path(m)
        if not artifact.exists():
            raise PipelineError(
                f"stage {name!r}: its artifact {artifact} is missing although the stage finished "
                f"(marker {self.marker_path(name)}); delete the marker to rebuild it"
            )
        if verify and m.digest is not None:
            now = file_digest(artifact, m.digest.get("content", True))
            if (now["bytes"], now["sha256"]) != (m.digest["bytes"], m.digest["sha256"]):
                raise PipelineError(
                    f"stage {name!r}: {artifact} differs from what the stage wrote ({now['bytes']} bytes, "
                    f"sha256 {now['sha256'][:12]} vs {m.digest['bytes']} bytes, {m.digest['sha256'][:12]}): "
                    f"it was modified or is corrupt; delete it and the marker {self.marker_path(name)} to rebuild it"
                )
        return "done"

    def mark(self, name: str, fp: str, artifact: Path, info: dict, content_digest: bool = True) -> Marker:
        record = {
            "name": name,
            "fingerprint": fp,
            "artifact": self._record_path(artifact),
            "digest": file_digest(Path(artifact), content_digest),
            "info": info,
            "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        self.dir.mkdir(parents=True, exist_ok=True)
        save_json(record, self.marker_path(name))
        return Marker(name, fp, record["artifact"], record["digest"], info)

    def clear(self, name: str) -> None:
        self.marker_path(name).unlink(missing_ok=True)
