"""Is the path ahead blocked? Sightings in the robot frame -> an ObstacleReport.

The robot sweeps a corridor as wide as its footprint plus a margin straight ahead. A sighting
is in that corridor when any part of it (its lateral span when the sighting has one, else
its width across the line of sight) comes within the half-width of the centre line; the
path is blocked when such an obstacle is nearer than the stop distance.

Two sources may speak: the detector (sightings of the classes it knows) and the
class-agnostic free-space check (`detection.free_space`: the nearest place in that corridor
where the floor stops, one "non_floor" sighting). `[camera] free_space` says how they are
fused (docs/free-space.md):

- "off": the detector alone (the free-space check is not run);
- "either": blocked when either source sees something in the path; both sources'
  sightings are reported;
- "both": the detector's sightings in the corridor count only when the free-space check
  also finds the floor stopping within its range (a detection of bare floor is dropped);
  its sightings elsewhere, and beyond the check's range, are kept;
- "only": the free-space check alone decides; the detector's in-corridor sightings are
  kept (with their classes) only where it finds the floor stopping, as in "both".

`fuse_verdicts` is the same rule on per-source yes/no answers (the evaluation's form);
`fuse_sightings` applies it to the sightings the daemon acts on. The report keeps what each
source said (`ObstacleReport.sources`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from alpha_n_daemon.messages import ObstacleReport, PathState, Sighting, SourceVerdict

#: `SourceVerdict.source` names
DETECTOR = "detector"
FREE_SPACE = "free_space"
#: the fusion rules (`[camera] free_space`)
FUSION_MODES = ("off", "either", "both", "only")


def forward_and_lateral(s: Sighting) -> tuple[float, float]:
    return s.distance_m * math.cos(s.bearing_rad), s.distance_m * math.sin(s.bearing_rad)


def in_corridor(s: Sighting, half_width_m: float) -> bool:
    forward, lateral = forward_and_lateral(s)
    if forward <= 0:
        return False
    if s.lateral_span_m is not None:
        right, left = s.lateral_span_m
        return right <= half_width_m and left >= -half_width_m
    return abs(lateral) - 0.5 * s.width_m <= half_width_m


@dataclass(frozen=True, slots=True)
class Verdict:
    """One source's answer: is something in the path (within the range asked about), and
    how far ahead of the lens is the nearest of it."""

    blocked: bool
    distance_m: float | None = None


def fuse_verdicts(mode: str, detector: Verdict, free_space: Verdict) -> Verdict:
    """The fused answer of `[camera] free_space` = `mode` (module doc)."""
    if mode == "off":
        return detector
    if mode == "either":
        if not (detector.blocked or free_space.blocked):
            return Verdict(False, None)
        return Verdict(True, _nearer(detector, free_space))
    if mode == "both":
        return detector if detector.blocked and free_space.blocked else Verdict(False, None)
    if mode == "only":
        if not free_space.blocked:
            return Verdict(False, None)
        return Verdict(True, _nearer(detector, free_space))
    raise ValueError(f"unknown free-space fusion {mode!r}; choose from {FUSION_MODES}")


def _nearer(a: Verdict, b: Verdict) -> float | None:
    ds = [v.distance_m for v in (a, b) if v.blocked and v.distance_m is not None]
    return min(ds) if ds else None


def fuse_sightings(mode: str, detector: Sequence[Sighting], free_space: Sighting | None,
                   free_space_range_m: float, half_width_m: float) -> list[Sighting]:
    """The sightings the daemon acts on under `mode`. `free_space` is the check's sighting
    (None: the floor reaches `free_space_range_m` ahead of the lens, the most it looked)."""
    if mode == "off":
        return list(detector)
    if mode == "either":
        return [*detector, *([free_space] if free_space is not None else [])]
    if mode not in ("both", "only"):
        raise ValueError(f"unknown free-space fusion {mode!r}; choose from {FUSION_MODES}")
    if free_space is not None:  # the floor stops: the detections in the path stand
        kept = list(detector)
        return kept + [free_space] if mode == "only" else kept
    # the floor reaches the range: what the check saw as floor cannot block the path
    return [s for s in detector if not in_corridor(s, half_width_m)
            or forward_and_lateral(s)[0] > free_space_range_m]


def nearest_ahead(sightings: Sequence[Sighting], half_width_m: float) -> Sighting | None:
    ahead = [s for s in sightings if in_corridor(s, half_width_m)]
    return min(ahead, key=lambda s: forward_and_lateral(s)[0], default=None)


def source_verdict(source: str, sightings: Sequence[Sighting], half_width_m: float,
                   stop_distance_m: float) -> SourceVerdict:
    """What one source's sightings say about the path (as the fused test asks it)."""
    nearest = nearest_ahead(sightings, half_width_m)
    if nearest is None:
        return SourceVerdict(source, PathState.CLEAR, None)
    forward = forward_and_lateral(nearest)[0]
    state = PathState.BLOCKED if forward <= stop_distance_m else PathState.CLEAR
    return SourceVerdict(source, state, forward, nearest.cls)


def assess_path(
    sightings: Sequence[Sighting],
    half_width_m: float,
    stop_distance_m: float,
    frame_captured_at: float,
    latency_s: float,
    now: float,
    *,
    free_space: Sighting | None = None,
    free_space_range_m: float | None = None,
    fusion: str = "off",
) -> ObstacleReport:
    """The report of one frame. `sightings` are the detector's; with `free_space_range_m`
    given the free-space check ran (its sighting `free_space`, None when the floor reached
    the range) and `fusion` joins the two."""
    sources: tuple[SourceVerdict, ...] = ()
    if free_space_range_m is not None and fusion != "off":
        fused = fuse_sightings(fusion, sightings, free_space, free_space_range_m, half_width_m)
        sources = (
            source_verdict(DETECTOR, sightings, half_width_m, stop_distance_m),
            source_verdict(FREE_SPACE, [] if free_space is None else [free_space],
                           half_width_m, stop_distance_m),
        )
    else:
        fused = list(sightings)
    nearest = nearest_ahead(fused, half_width_m)
    blocked = nearest is not None and forward_and_lateral(nearest)[0] <= stop_distance_m
    return ObstacleReport(
        state=PathState.BLOCKED if blocked else PathState.CLEAR,
        nearest=nearest,
        sightings=tuple(fused),
        frame_captured_at=frame_captured_at,
        latency_s=latency_s,
        t=now,
        sources=sources,
        fusion=fusion if sources else "off",
    )


def unknown_report(now: float, captured_at: float | None = None) -> ObstacleReport:
    return ObstacleReport(PathState.UNKNOWN, None, (), now if captured_at is None else captured_at,
                          0.0, now)
