"""What every trainer of the project shares: the progress bar and the resumable checkpoint.

The tracer (:mod:`ltodo.perception.train`), the endpoint detector
(:mod:`ltodo.perception.endpoint_train`) and the over/under classifier
(:mod:`ltodo.topology.train_classifier`) all train a small network step by step from a per-step
random stream, so a run that resumes from its checkpoint ends with the same weights as one that
never stopped; the checkpoint therefore holds the model, the optimiser, the schedule, the step,
the loss history and the training time so far.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ltodo.torch_import import torch


def progress_bar(done: int, total: int, t0: float, extra: str) -> None:
    """One ``\\r``-rewritten progress line on stderr: bar, steps, elapsed and remaining seconds."""
    frac = done / max(total, 1)
    el = time.monotonic() - t0
    eta = el / max(frac, 1e-9) - el
    sys.stderr.write(f"\r[{'#' * int(30 * frac):<30}] {done}/{total} {el:5.0f}s eta {eta:5.0f}s {extra}")
    sys.stderr.flush()


@dataclass
class Resumable:
    """A model, its optimiser and schedule, and where the run stands; saved and loaded as one file."""

    model: torch.nn.Module
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LRScheduler
    step: int = 0
    losses: list[float] = field(default_factory=list)
    seconds: float = 0.0  # training time of earlier sessions of this run

    @classmethod
    def adamw(
        cls, model: torch.nn.Module, lr: float, weight_decay: float, steps: int, pct_start: float
    ) -> Resumable:
        """AdamW under a one-cycle schedule over ``steps`` steps (every trainer's optimiser)."""
        opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
        sched = torch.optim.lr_scheduler.OneCycleLR(
            opt, max_lr=lr, total_steps=max(steps, 1), pct_start=pct_start
        )
        return cls(model, opt, sched)

    def update(self, loss: torch.Tensor) -> None:
        """One optimiser and schedule step on ``loss``; counts the step and keeps the loss."""
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()
        self.sched.step()
        self.step += 1
        self.losses.append(float(loss))

    def report(self, total: int, t0: float, show: bool, path: Path, every: int, last: bool = False) -> None:
        """After a step: the progress line (``show``), and the checkpoint every ``every`` steps, at
        the end of the run (step ``total``) and when ``last``."""
        if show:
            progress_bar(self.step, total, t0, f"loss {sum(self.losses[-50:]) / len(self.losses[-50:]):.4f}")
        if self.step % every == 0 or self.step == total or last:
            self.save(path, time.monotonic() - t0)

    def load(self, path: Path) -> bool:
        """Resume from ``path`` if it exists; True when it did."""
        if not path.exists():
            return False
        ck = torch.load(path, map_location="cpu", weights_only=False)
        self.model.load_state_dict(ck["model"])
        self.opt.load_state_dict(ck["opt"])
        self.sched.load_state_dict(ck["sched"])
        self.step, self.losses, self.seconds = ck["step"], ck["losses"], ck.get("seconds", 0.0)
        return True

    def save(self, path: Path, session_seconds: float) -> None:
        """Write the checkpoint; ``session_seconds`` is this session's training time so far."""
        torch.save(
            {
                "model": self.model.state_dict(),
                "opt": self.opt.state_dict(),
                "sched": self.sched.state_dict(),
                "step": self.step,
                "losses": self.losses,
                "seconds": self.seconds + session_seconds,
            },
            path,
        )
