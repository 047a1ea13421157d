"""Recording and writing of run logs: TensorBoard with namespaced tags."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from torch.utils.tensorboard import SummaryWriter

from sdsnet.sim.rollout import RolloutResult


class RunLogger:
    """Thin wrapper over ``SummaryWriter``: ``record`` scalars, then ``dump(step)``; figures; config text.

    Tags: ``track/error_pct/<case>/<state>``, ``track/control/<case>/<control>`` per control step,
    ``metrics/<case>/...`` per run, ``perf/env_steps_per_s``. ``enabled=False`` writes nothing.
    """

    def __init__(self, log_dir: Path, enabled: bool = True) -> None:
        self.enabled = enabled
        self.writer = SummaryWriter(log_dir=str(log_dir)) if enabled else None
        self._pending: dict[str, float] = {}

    def record(self, tag: str, value: float) -> None:
        """Queue a scalar for the next ``dump``."""
        self._pending[tag] = float(value)

    def dump(self, step: int) -> None:
        """Write the queued scalars at ``step``."""
        if self.writer is not None:
            for tag, value in self._pending.items():
                self.writer.add_scalar(tag, value, step)
        self._pending.clear()

    def trajectories(
        self,
        result: RolloutResult,
        names: list[str],
        state_names: tuple[str, ...],
        control_names: tuple[str, ...],
        prefix: str = "track",
    ) -> None:
        """Per-control-step errors and controls of each case (from a recorded rollout), as
        ``<prefix>/error_pct/<case>/<state>`` and ``<prefix>/control/<case>/<control>`` at step k."""
        if self.writer is None or result.error_pct is None:
            return
        err = result.error_pct.detach().cpu()
        u = result.u.detach().cpu()
        for k in range(err.shape[0]):
            for i, name in enumerate(names):
                if bool(result.diverged[i]) and float(result.t[k]) >= float(result.diverged_at_s[i]):
                    continue
                for j, s in enumerate(state_names):
                    self.record(f"{prefix}/error_pct/{name}/{s}", float(err[k, i, j]))
                if k < u.shape[0]:
                    for j, c in enumerate(control_names):
                        self.record(f"{prefix}/control/{name}/{c}", float(u[k, i, j]))
            self.dump(k)

    def figure(self, tag: str, fig: Figure, step: int = 0) -> None:
        """Log a matplotlib figure (it stays open for saving to PNG)."""
        if self.writer is not None:
            self.writer.add_figure(tag, fig, step, close=False)

    def image(self, tag: str, image: np.ndarray, step: int = 0) -> None:
        """Log an already rendered figure, ``image: (H, W, 3)`` uint8."""
        if self.writer is not None:
            self.writer.add_image(tag, image, step, dataformats="HWC")

    def text(self, tag: str, text: str) -> None:
        """Log text (markdown; wrap code in a fenced block)."""
        if self.writer is not None:
            self.writer.add_text(tag, text, 0)

    def close(self) -> None:
        """Flush and close the writer."""
        if self.writer is not None:
            self.writer.flush()
            self.writer.close()
