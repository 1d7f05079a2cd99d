"""Figures of a bench spin test: how fast and how well a wheel held its commanded speed."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class SpinFigures:
    target_rpm: float
    settle_time_s: float | None  # first time after which the speed stays within the band
    mean_error_rpm: float  # over the last second, signed (measured - target), 0.2 s averages
    max_error_rpm: float  # over the last second, absolute, 0.2 s averages
    final_rpm: float  # mean over the last second

    def as_dict(self) -> dict[str, float | None]:
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


def spin_figures(times: Sequence[float], rpms: Sequence[float], target_rpm: float,
                 band: float = 0.05, last_s: float = 1.0) -> SpinFigures:
    """`times` start at the command (t = 0); `band` is the settling band (5% of target)."""
    if not times:
        raise ValueError("no samples")
    tolerance = abs(target_rpm) * band
    # Judge on a 0.2 s moving average: a coarse encoder's single estimates jump by whole
    # counts (one count in a 0.1 s window of a 20-slot disc is 7.5% at 200 RPM).
    smooth = _moving_average(times, rpms, SMOOTHING_S)
    settle = None
    for i in range(len(times)):
        if all(abs(r - target_rpm) <= tolerance for r in smooth[i:]):
            settle = times[i]
            break
    end = times[-1]
    tail = [r - target_rpm for t, r in zip(times, smooth) if t >= end - last_s]
    final = [r for t, r in zip(times, rpms) if t >= end - last_s]
    return SpinFigures(target_rpm, settle, sum(tail) / len(tail), max(abs(e) for e in tail),
                       sum(final) / len(final))


SMOOTHING_S = 0.2


def _moving_average(
    times: Sequence[float], values: Sequence[float], window_s: float
) -> list[float]:
    out, start, total = [], 0, 0.0
    for i, (t, v) in enumerate(zip(times, values)):
        total += v
        while times[start] < t - window_s:
            total -= values[start]
            start += 1
        out.append(total / (i - start + 1))
    return out
