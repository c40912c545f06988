"""A training run's metrics: OUT/metrics.csv (one row per logged step and per validation) and, when
tensorboard is installed, OUT/tb. A resumed run drops the rows past its step and appends."""

from __future__ import annotations

import csv
from pathlib import Path

from .resume import trim_metrics


class MetricsLog:
    """`samples_per_s` is wall-clock throughput; `samples_per_cpu_s` divides by the process's CPU time
    instead, the throughput per core a shared machine would give an idle one (with one torch thread)."""

    FIELDS = ["step", "loss", "lr", "m", "val_loss", "action_mse", "state_mse", "samples_per_s", "elapsed_s",
              "samples_per_cpu_s"]

    def __init__(self, path: Path, resume: bool, start: int = 0):
        self.path = path
        new = not (resume and path.is_file())
        if not new:
            trim_metrics(path, start, self.FIELDS)
        self.f = open(path, "w" if new else "a", newline="")
        self.w = csv.DictWriter(self.f, fieldnames=self.FIELDS)
        if new:
            self.w.writeheader()
        self.tb = None
        try:
            from torch.utils.tensorboard import SummaryWriter  # only if tensorboard is installed

            self.tb = SummaryWriter(str(path.parent / "tb"))
        except Exception:
            self.tb = None

    def write(self, row: dict) -> None:
        self.w.writerow({k: row.get(k, "") for k in self.FIELDS})
        self.f.flush()
        if self.tb is not None:
            for k, v in row.items():
                if k != "step" and isinstance(v, (int, float)):
                    self.tb.add_scalar(k, v, row["step"])

    def close(self) -> None:
        self.f.close()
        if self.tb is not None:
            self.tb.close()
