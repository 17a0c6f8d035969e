"""Shared helpers of the Street2GIS trainers: one-thread torch, curve log, wall-clock schedule."""
import json
import time
from pathlib import Path

import numpy as np

DOCS = Path(__file__).resolve().parents[1] / "docs"


def print_flushed(message):
    """The trainers' default log: stdout, at once (make train is watched live)."""
    print(message, flush=True)


def torch_single_thread(seed=0):
    import torch
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    return torch


class Curve:
    """Training curve: rows of (step, seconds, train loss, val metrics...), saved as JSON.
    Each row is printed, or given to ``log`` (a Processing log: qgis_process --json keeps
    stdout for its JSON)."""
    def __init__(self, name, log=print_flushed):
        self.name = name
        self.rows = []
        self.start = time.time()
        self.log = log

    def add(self, step, **values):
        row = {"step": step, "seconds": round(time.time() - self.start, 1)}
        row.update({k: float(v) for k, v in values.items()})
        self.rows.append(row)
        self.log(f"{self.name} {json.dumps(row)}")

    def save(self, quick):
        if quick:
            return
        DOCS.mkdir(exist_ok=True)
        (DOCS / f"curve_{self.name}.json").write_text(json.dumps(self.rows, indent=1))
        self.plot()

    def plot(self):
        """docs/curve_<name>.png: one panel per logged value (nothing without matplotlib)."""
        try:
            import matplotlib
            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
        except ImportError:
            return
        DOCS.mkdir(exist_ok=True)
        keys = [k for k in self.rows[0] if k not in ("step", "seconds")]
        fig, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys), 3))
        axes = np.atleast_1d(axes)
        for ax, k in zip(axes, keys):
            pts = [(r["step"], r[k]) for r in self.rows if k in r]
            ax.plot(*zip(*pts))
            ax.set_title(k)
            ax.set_xlabel("step")
        fig.suptitle(self.name)
        fig.tight_layout()
        fig.savefig(DOCS / f"curve_{self.name}.png", dpi=80)
        plt.close(fig)


class WallClockSchedule:
    """Learning rate by the fraction of a wall-clock budget spent (warm-up, then
    cosine decay), so a training fits its time on a shared CPU whatever the
    load; ``done()`` says when to stop. The step count reached is logged."""
    def __init__(self, optimizer, max_lr, budget_s, max_steps, warmup=0.05):
        self.opt, self.max_lr, self.budget, self.max_steps, self.warmup = optimizer, max_lr, budget_s, max_steps, warmup
        self.start = time.time()
        self.steps = 0
        # the first step already warms up: the optimiser's own learning rate would make it a full
        # step (Adam moves every weight by about the learning rate), which breaks a model it continues
        self._set(self.max_lr * 1e-3)

    def fraction(self):
        return min(max((time.time() - self.start) / self.budget, self.steps / self.max_steps), 1.0)

    def step(self):
        self.steps += 1
        f = self.fraction()
        lr = self.max_lr * (f / self.warmup if f < self.warmup else 0.5 * (1 + np.cos(np.pi * (f - self.warmup) / (1 - self.warmup))))
        self._set(max(lr, self.max_lr * 1e-3))

    def _set(self, lr):
        for g in self.opt.param_groups:
            g["lr"] = lr

    def done(self):
        return self.fraction() >= 1.0
