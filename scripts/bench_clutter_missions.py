"""Cluttered-corridor missions: many seeded runs of the whole simulated daemon (virtual time).

Each seed scatters 3-5 obstacles (boxes, bins, chairs) along the shipped map's route A-D-E-F,
each leaving a passable gap, and runs the delivery A -> F once with the obstacles and once
without (the baseline; no wheel slip, so relocations do not muddy the path length). Reports
the success rate (completed, no contact), the minimum clearance between the robot's footprint
and any obstacle or wall, the extra path length against the obstacle-free run, and the local
planner's time per control step.

    .venv/bin/python scripts/bench_clutter_missions.py [--runs 200]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from alpha_n_daemon.config import load_config, validate_config  # noqa: E402
from alpha_n_daemon.navigation.local_planner import LocalPlanner  # noqa: E402
from alpha_n_daemon.runtime.logging import (
    MissionContext,  # noqa: E402
    configure_logging,  # noqa: E402
)
from alpha_n_daemon.runtime.supervisor import Daemon  # noqa: E402
from alpha_n_daemon.runtime.virtual_time import VirtualTimeLoop  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
ROUTE = [((0, 0), (6, 0)), ((6, 0), (6, 5)), ((6, 5), (6, 13))]  # (row, col) A-D, D-E, E-F
STEP_TIMES: list[float] = []


def timed_step(original):
    def step(self, *args, **kwargs):
        t0 = time.perf_counter()
        out = original(self, *args, **kwargs)
        STEP_TIMES.append(time.perf_counter() - t0)
        return out
    return step


def clutter(rng: np.random.Generator) -> list[dict]:
    """3-5 obstacles on the route, each passable: a gap of >= 0.45 m on one side, and at
    least 1.2 m along the route from the others (two side by side could close the way)."""
    obstacles, placed = [], []
    count = int(rng.integers(3, 6))
    while len(obstacles) < count:
        leg = int(rng.integers(0, len(ROUTE)))
        (r0, c0), (r1, c1) = ROUTE[leg]
        f = rng.uniform(0.25, 0.75)
        at = leg * 100 + f * (abs(r1 - r0) + abs(c1 - c0))
        if any(abs(at - other) < 1.2 for other in placed):
            continue
        placed.append(at)
        radius = float(rng.uniform(0.1, 0.25))
        # a gap of at least 0.45 m on the far side (the robot needs 0.4 m with its margin)
        offset = float(rng.uniform(max(0.0, radius - 0.15), 0.35)) * rng.choice([-1, 1])
        row, col = r0 + f * (r1 - r0), c0 + f * (c1 - c0)
        if r0 == r1:
            row += offset
        else:
            col += offset
        obstacles.append({"row": row, "col": col, "radius_m": radius,
                          "cls": str(rng.choice(["box", "bin", "chair"]))})
    return obstacles


def run_one(raw: dict) -> tuple[object, float, float]:
    daemon = Daemon(validate_config(raw))
    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        runner.run(daemon.run())
    (m,) = daemon.executor.results
    gap = math.inf if m.min_clearance_m is None else m.min_clearance_m
    return m, gap, daemon.devices.world.distance_m


def main() -> None:
    configure_logging("console", MissionContext(), "error", stream=sys.stderr)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200)
    args = parser.parse_args()
    LocalPlanner.step = timed_step(LocalPlanner.step)
    base = load_config(REPO / "config.toml").model_dump(by_alias=True)
    results = []
    t0 = time.perf_counter()
    for seed in range(args.runs):
        rng = np.random.default_rng(1000 + seed)
        sim = {**base["simulation"], "seed": seed, "wheel_slip": 0.0,
               "tag_read_probability": 1.0}
        mission = [{"source": "A", "destination": "F", "wait_s": 0, "return_to_source": False}]
        clear = {**base, "simulation": {**sim, "obstacles": []}, "missions": mission}
        busy = {**base, "simulation": {**sim, "obstacles": clutter(rng)}, "missions": mission}
        m0, _, d0 = run_one(clear)
        m, gap, d = run_one(busy)
        ok = m.status == "completed" and m.collisions == 0
        results.append((ok, gap, d / d0 - 1.0, m.status, m.collisions, m.failure))
        if not ok:
            print(f"  seed {seed}: {m.status} collisions={m.collisions} {m.failure}",
                  file=sys.stderr)
    ok = np.array([r[0] for r in results])
    gaps = np.array([r[1] for r in results])
    extra = np.array([r[2] for r in results])
    steps = np.array(STEP_TIMES) * 1e3
    print(f"cluttered missions: {args.runs} seeded runs of A -> F (3-5 obstacles each), "
          f"{time.perf_counter() - t0:.0f} s")
    print(f"  success (delivered, no contact)  {ok.sum()}/{len(ok)} = {ok.mean():.1%}")
    print(f"  min clearance to obstacles       min {gaps.min():.3f} m, p5 "
          f"{np.percentile(gaps, 5):.3f} m, median {np.median(gaps):.3f} m")
    print(f"  extra path vs obstacle-free run  median {np.median(extra):.1%}, p95 "
          f"{np.percentile(extra, 95):.1%}, max {extra.max():.1%}")
    print(f"  local planner step               p50 {np.percentile(steps, 50):.2f} ms, p99 "
          f"{np.percentile(steps, 99):.2f} ms, max {steps.max():.2f} ms over {steps.size} "
          f"steps (control period 50 ms)")


if __name__ == "__main__":
    main()
