"""Training logs: JSON lines + CSV (one row per logged step) and a PNG loss plot."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path


class TrainLog:
    """Appends records to <run>/log.jsonl and <run>/log.csv; on resume, drops rows past the resumed step."""

    FIELDS = ("step", "loss", "val_loss", "lr", "grad_norm", "ema_decay", "samples_per_s", "elapsed_s")

    def __init__(self, run_dir: Path, resume_step: int | None = None):
        self.jsonl = Path(run_dir) / "log.jsonl"
        self.csv = Path(run_dir) / "log.csv"
        self.records: list[dict] = []
        if resume_step is not None and self.jsonl.exists():
            for line in self.jsonl.read_text().splitlines():
                if line.strip():
                    rec = json.loads(line)
                    if rec["step"] <= resume_step:
                        self.records.append(rec)
        self._rewrite()

    def _rewrite(self) -> None:
        tmp = self.jsonl.with_suffix(".jsonl.tmp")
        tmp.write_text("".join(json.dumps(r) + "\n" for r in self.records))
        os.replace(tmp, self.jsonl)
        tmp = self.csv.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.FIELDS, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(self.records)
        os.replace(tmp, self.csv)

    def append(self, record: dict) -> None:
        self.records.append(record)
        with open(self.jsonl, "a") as f:
            f.write(json.dumps(record) + "\n")
        with open(self.csv, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.FIELDS, extrasaction="ignore").writerow(record)

    def plot(self, path: Path, title: str = "") -> None:
        """Training (and validation) loss vs step, log scale, to a PNG written atomically."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        train = [(r["step"], r["loss"]) for r in self.records if r.get("loss") is not None]
        val = [(r["step"], r["val_loss"]) for r in self.records if r.get("val_loss") is not None]
        fig, ax = plt.subplots(figsize=(7, 4))
        if train:
            ax.plot(*zip(*train), label="train loss", lw=1)
        if val:
            ax.plot(*zip(*val), "o-", label="validation loss (EMA)", ms=3)
        ax.set_xlabel("step")
        ax.set_ylabel("MSE (normalized)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend()
        ax.set_title(title)
        fig.tight_layout()
        tmp = Path(path).with_suffix(".tmp.png")
        fig.savefig(tmp, dpi=100)
        plt.close(fig)
        os.replace(tmp, path)
