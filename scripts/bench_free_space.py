"""Free-space check benchmark: milliseconds per frame on one core, at the camera's resolution.

Runs `detection.free_space.FreeSpaceChecker` as the camera task does (online: the floor
model kept and updated from frame to frame) and as the evaluation does (every frame cold:
the model learned from that frame alone), on rendered 320 x 240 corridor frames of the
shipped camera, with OpenCV held to one thread. Prints p50 / p90 / max per frame.

    .venv/bin/python scripts/bench_free_space.py [--frames 200] [--repeat 3] [--size 320x240]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from alpha_n_daemon.detection.camera_model import CameraConfig
from alpha_n_daemon.detection.free_space import FreeSpaceChecker
from alpha_n_daemon.detection.training.synth import SyntheticDataset
from alpha_n_daemon.detection.training.synth_render import render_view


def _frames(n: int, width: int, height: int, run: int = 20) -> list[np.ndarray]:
    """`n` frames: runs of `run` frames of one scene each, the robot 2.5 cm further on
    each frame (0.25 m/s at 10 frames per second), as the camera task sees them."""
    ds = SyntheticDataset(max(1, n // run + 1), seed=11, image_size=(width, height))
    out: list[np.ndarray] = []
    for i in range(len(ds)):
        pose, walls, obstacles, style = ds.scene(i)
        x, y, heading = pose
        for k in range(run):
            d = 0.025 * k
            at = (x + d * np.cos(heading), y + d * np.sin(heading), heading)
            out.append(render_view(ds.camera, at, walls, obstacles, style,
                                   np.random.default_rng([i, k])).image)
            if len(out) == n:
                return out
    return out


def _time(checker_for, frames: list[np.ndarray], repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        checker = checker_for()
        checker.check(frames[0])  # geometry tables are built once per checker and size
        for image in frames:
            t0 = time.perf_counter()
            checker.check(image)
            out.append((time.perf_counter() - t0) * 1e3)
    return out


def _line(name: str, ms: list[float]) -> str:
    ms = sorted(ms)
    p90 = ms[int(0.9 * (len(ms) - 1))]
    return (f"{name:<34} p50 {statistics.median(ms):6.2f} ms  p90 {p90:6.2f} ms  "
            f"max {ms[-1]:6.2f} ms  ({len(ms)} frames)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--size", default="320x240")
    args = ap.parse_args(argv)
    width, height = (int(v) for v in args.size.lower().split("x"))
    cv2.setNumThreads(1)
    camera = CameraConfig(image_width=width, image_height=height)
    frames = _frames(args.frames, width, height)
    print(f"{len(frames)} rendered {width}x{height} frames, OpenCV on 1 thread")
    online = _time(lambda: FreeSpaceChecker(camera, 0.2, 3.0, online=True), frames,
                   args.repeat)
    cold = _time(lambda: FreeSpaceChecker(camera, 0.2, 3.0, online=False), frames,
                 args.repeat)
    print(_line("online (the camera task)", online))
    print(_line("cold (each frame learns the floor)", cold))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
