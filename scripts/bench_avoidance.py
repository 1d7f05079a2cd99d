#!/usr/bin/env python3
"""Benchmark the local planner (improved DWA + APF) on seeded cluttered corridor routes.

Each run drives `alpha_n_daemon.navigation.evaluation.cluttered_route(seed, legs=...)`
closed-loop (ideal unicycle, 10 Hz control) and reports:

* success rate: reached the last waypoint within the time limit without contact;
* minimum clearance per run (robot surface to nearest obstacle/wall surface): p5, median;
* extra path length against the same route driven with no obstacles;
* time per `LocalPlanner.step`: p50 / p99 over every step of every run.

Usage: .venv/bin/python scripts/bench_avoidance.py [--runs 200] [--legs 3]
       [--perception truth|memory]
"""

from __future__ import annotations

import argparse
import math
import platform
import time

import numpy as np

from alpha_n_daemon.navigation.config import AvoidanceConfig
from alpha_n_daemon.navigation.evaluation import Camera, cluttered_route, run_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=200, help="seeded runs (default 200)")
    ap.add_argument(
        "--legs", type=int, default=3, help="corridor legs per route (default 3)"
    )
    ap.add_argument("--leg-length", type=float, default=5.0, help="metres per leg")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument(
        "--perception",
        choices=("truth", "memory"),
        default="truth",
        help="all obstacles known, or a camera cone feeding ObstacleMemory",
    )
    ap.add_argument(
        "--fov-deg",
        type=float,
        default=120.0,
        help="camera cone for --perception memory",
    )
    args = ap.parse_args()

    cfg = AvoidanceConfig()
    camera = Camera(fov_rad=math.radians(args.fov_deg))
    free = run_scenario(
        cluttered_route(
            0, legs=args.legs, leg_length_m=args.leg_length, with_obstacles=False
        ),
        cfg,
    )
    if not free.reached:
        raise SystemExit(
            "the obstacle-free route was not driven: the planner is broken"
        )

    t0 = time.perf_counter()
    ok, contacts, timeouts, gave_up = 0, 0, 0, 0
    clear, extra, durations, steps, cpu = [], [], [], [], []
    n_obstacles = 0
    for seed in range(args.first_seed, args.first_seed + args.runs):
        sc = cluttered_route(seed, legs=args.legs, leg_length_m=args.leg_length)
        n_obstacles += len(sc.static)
        r = run_scenario(sc, cfg, perception=args.perception, camera=camera)
        steps.append(r.step_times_s)
        cpu.append(r.step_cpu_s)
        clear.append(r.min_clearance_m)
        contacts += r.contact
        if r.reached and not r.contact:
            ok += 1
            extra.append(r.path_length_m / free.path_length_m - 1.0)
            durations.append(r.time_s)
        elif r.exhausted:
            gave_up += 1
        elif not r.reached:
            timeouts += 1
    wall = time.perf_counter() - t0
    st = np.concatenate(steps) * 1e3
    ct = np.concatenate(cpu) * 1e3
    clear_a = np.array(clear)
    extra_a = np.array(extra) * 100.0

    print(
        f"local planner benchmark: {args.runs} runs, {args.legs} legs x {args.leg_length} m, "
        f"{n_obstacles / args.runs:.1f} boxes per route, perception={args.perception}"
    )
    print(
        f"  machine: {platform.machine()} {platform.processor() or ''} python "
        f"{platform.python_version()}, numpy {np.__version__}"
    )
    print(
        f"  success rate        {ok}/{args.runs} = {ok / args.runs:.1%} "
        f"(contacts {contacts}, gave up {gave_up}, timed out {timeouts})"
    )
    print(
        f"  min clearance (m)   p5 {np.percentile(clear_a, 5):.3f}  median "
        f"{np.median(clear_a):.3f}  worst {clear_a.min():.3f}  (margin {cfg.safety_margin_m})"
    )
    if len(extra_a):
        print(
            f"  extra path length   median {np.median(extra_a):.1f}%  p95 "
            f"{np.percentile(extra_a, 95):.1f}%  (obstacle-free path {free.path_length_m:.2f} m)"
        )
        print(
            f"  time to goal (s)    median {np.median(durations):.1f}  p95 "
            f"{np.percentile(durations, 95):.1f}  (obstacle-free {free.time_s:.1f})"
        )
    print(
        f"  step time (ms)      p50 {np.percentile(st, 50):.2f}  p99 {np.percentile(st, 99):.2f}"
        f"  max {st.max():.2f}  over {len(st)} steps "
        f"(control period {cfg.control_period_s * 1e3:.0f} ms)"
    )
    print(
        f"  step CPU time (ms)  p50 {np.percentile(ct, 50):.2f}  p99 {np.percentile(ct, 99):.2f}"
        f"  max {ct.max():.2f}  (the same steps, without time lost to other processes)"
    )
    print(f"  wall time           {wall:.1f} s")


if __name__ == "__main__":
    main()
