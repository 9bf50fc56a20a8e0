"""The shaping coefficient λ of the training reward ``sparse + λ · shaped`` and its annealing (spec §4)."""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class LinearShapingSchedule:
    """λ = start + (end - start) · min(1, frames / horizon_frames): the paper's LinearAnnealer (1 → 0 over 2.5e6
    env steps; 3.5e6 for Coordination Ring). ``frames`` counts env steps (one per game per step)."""

    start: float = 1.0
    end: float = 0.0
    horizon_frames: float = 2.5e6

    def __post_init__(self):
        for name in ("start", "end", "horizon_frames"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"LinearShapingSchedule.{name} must be finite, got {getattr(self, name)}")
        if self.horizon_frames <= 0:
            raise ValueError(f"LinearShapingSchedule.horizon_frames must be > 0, got {self.horizon_frames}")

    def __call__(self, frames: int) -> float:
        return self.start + (self.end - self.start) * min(1.0, frames / self.horizon_frames)


@dataclass(frozen=True)
class ConstantShaping:
    """A fixed λ (e.g. 0 for sparse-only evaluation)."""

    value: float

    def __post_init__(self):
        if not math.isfinite(self.value):
            raise ValueError(f"shaping coefficient must be finite, got {self.value}")

    def __call__(self, frames: int) -> float:
        return self.value


def as_schedule(shaping) -> LinearShapingSchedule | ConstantShaping:
    """A number becomes a constant; any callable frames -> λ is used as is."""
    if isinstance(shaping, bool):
        raise TypeError("shaping must be a number or a schedule (a callable frames -> coefficient), got a bool")
    if isinstance(shaping, (int, float)):
        return ConstantShaping(float(shaping))
    if callable(shaping):
        return shaping
    raise TypeError(f"shaping must be a number or a schedule (a callable frames -> coefficient), got {shaping!r}")
