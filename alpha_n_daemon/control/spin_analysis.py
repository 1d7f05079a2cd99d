"""Figures of a bench spin test: how fast and how well a wheel held its commanded speed."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class SpinFigures:
    target_rpm: float
    settle_time_s: float | None  # first time after which the speed stays within the band
    mean_error_rpm: float  # over the last second, signed (measured - target)
    max_error_rpm: float  # over the last second, absolute
    final_rpm: float

    def as_dict(self) -> dict[str, float | None]:
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


def spin_figures(times: Sequence[float], rpms: Sequence[float], target_rpm: float,
                 band: float = 0.05, last_s: float = 1.0) -> SpinFigures:
    """`times` start at the command (t = 0); `band` is the settling band (5% of target)."""
    if not times:
        raise ValueError("no samples")
    tolerance = abs(target_rpm) * band
    settle = None
    for i in range(len(times)):
        if all(abs(r - target_rpm) <= tolerance for r in rpms[i:]):
            settle = times[i]
            break
    end = times[-1]
    tail = [r - target_rpm for t, r in zip(times, rpms) if t >= end - last_s]
    return SpinFigures(target_rpm, settle, sum(tail) / len(tail), max(abs(e) for e in tail),
                       rpms[-1])
