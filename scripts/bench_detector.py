"""Detector benchmark: per-frame latency and FPS on this CPU, and what inference on the
detector's worker thread does to the event loop.

1. The shipped model (`[detector]` defaults; its weights when `alpha_n_daemon/models/`
   has them, else the same network freshly initialised: the cost is the same, except that
   an untrained network's proposals and detections are random) and the paper's full-width
   VGG16 (width 1.0, no batch norm, 600 px input, fc 4096), both through `LiveDetector`
   exactly as the daemon runs them (frame -> boxes -> sightings), on rendered 320 x 240
   corridor frames, with `--threads` torch threads.
2. Event-loop lag: an asyncio loop runs a 50 Hz periodic task (the speed loop's rate) that
   records how late each tick fires, first idle, then while the shipped model runs back to
   back on a ThreadWorker; printed side by side with the ratios.

    .venv/bin/python scripts/bench_detector.py [--frames 30] [--full-frames 2] [--threads 2]
        [--weights PATH|builtin|none] [--skip-full] [--lag-s 3] [--spin]

Torch is imported only after the detector's thread set-up (OMP_WAIT_POLICY=PASSIVE unless
`--spin`), as in the daemon; the timings are host CPU timings, not a Raspberry Pi's.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from alpha_n_daemon.detection.config import DetectorConfig
from alpha_n_daemon.detection.live_detector import LiveDetector
from alpha_n_daemon.detection.training.synth import SyntheticDataset
from alpha_n_daemon.perception.camera_section import CameraSection
from alpha_n_daemon.runtime.workers import ThreadWorker

TARGET_FPS = 10.0
TICK_HZ = 50.0


def _frames(n: int) -> list[np.ndarray]:
    """Corridor scenes as the robot's camera sees them (obstacles in most of them)."""
    ds = SyntheticDataset(max(n, 1), seed=11)
    return [ds.frame(i).image for i in range(n)]


def _shipped_weights(arg: str | None) -> str | None:
    if arg is not None:
        return None if arg.lower() == "none" else arg
    # the packaged model, once the training work has put it there
    path = Path(__file__).resolve().parents[1] / "alpha_n_daemon" / "models" / "detector.pt"
    return "builtin" if path.exists() else None


def _shipped_config(threads: int, weights: str | None) -> DetectorConfig:
    return DetectorConfig(torch_threads=threads, weights=weights)


def _full_config(threads: int) -> DetectorConfig:
    fields: dict[str, object] = {"width_multiplier": 1.0, "input_size": 600, "fc_width": 4096,
                                 "torch_threads": threads, "weights": None}
    if "batch_norm" in DetectorConfig.model_fields:
        fields["batch_norm"] = False  # the paper's VGG16 has none
    return DetectorConfig(**fields)


def _ms(values: list[float]) -> dict[str, float]:
    arr = np.asarray(values) * 1e3
    return {"mean": float(arr.mean()), "min": float(arr.min()),
            "p50": float(np.percentile(arr, 50)), "p90": float(np.percentile(arr, 90)),
            "max": float(arr.max())}


def _backbone_ms(detector: LiveDetector, cfg: DetectorConfig, frame: np.ndarray,
                 n: int) -> float:
    """Median time of the VGG16 convolutions alone, on the preprocessed frame."""
    import torch

    from alpha_n_daemon.detection.model import preprocess

    tensor, _ = preprocess(frame, cfg.input_size, cfg.max_input_size, cfg.pixel_mean_bgr,
                           cfg.pixel_std_bgr)
    times = []
    with torch.inference_mode():
        for _ in range(n):
            start = time.perf_counter()
            detector.model.backbone(tensor)
            times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def time_detector(name: str, cfg: DetectorConfig, frames: list[np.ndarray], n: int,
                  warmup: int) -> tuple[LiveDetector, dict[str, float]]:
    t0 = time.perf_counter()
    detector = LiveDetector.from_config(cfg, CameraSection())
    build_s = time.perf_counter() - t0
    for i in range(warmup):
        detector.detect(frames[i % len(frames)])
    latencies, found = [], 0
    for i in range(n):
        start = time.perf_counter()
        found += len(detector.detect(frames[i % len(frames)]))
        latencies.append(time.perf_counter() - start)
    stats = _ms(latencies)
    stats["fps"] = 1e3 / stats["mean"]
    params = sum(p.numel() for p in detector.model.parameters())
    print(f"\n{name}: width {cfg.width_multiplier}, input {cfg.input_size} px, fc {cfg.fc_width}, "
          f"{params / 1e6:.1f} M parameters, weights {cfg.weights or 'untrained'}, "
          f"built in {build_s:.1f} s")
    print(f"  {n} frames (after {warmup} warm-up): mean {stats['mean']:.1f} ms, "
          f"min {stats['min']:.1f}, p50 {stats['p50']:.1f}, p90 {stats['p90']:.1f}, "
          f"max {stats['max']:.1f} ms -> {stats['fps']:.2f} FPS "
          f"(best frame: {1e3 / stats['min']:.1f} FPS; "
          f"{found / n:.1f} obstacle sightings per frame)")
    backbone = _backbone_ms(detector, cfg, frames[0], max(1, min(n, 5)))
    print(f"  of which the VGG16 convolutions: {backbone:.1f} ms (median); RPN, proposals, "
          f"RoI pooling, head and NMS the rest")
    return detector, stats


async def _lateness(seconds: float, busy=None) -> tuple[list[float], int]:
    """Lateness of each 50 Hz tick over `seconds`; `busy()` runs meanwhile if given."""
    loop = asyncio.get_running_loop()
    late: list[float] = []
    stop = loop.time() + seconds
    done = 0

    async def ticker() -> None:
        due = loop.time()
        while due < stop:
            due += 1.0 / TICK_HZ
            await asyncio.sleep(max(0.0, due - loop.time()))
            late.append(max(0.0, loop.time() - due))

    async def worker() -> None:
        nonlocal done
        while loop.time() < stop:
            await busy()
            done += 1

    tasks = [ticker()] + ([worker()] if busy is not None else [])
    await asyncio.gather(*tasks)
    return late, done


async def loop_lag(detector: LiveDetector, frame: np.ndarray, seconds: float) -> None:
    idle, _ = await _lateness(seconds)
    pool = ThreadWorker("detector")
    try:
        busy, n = await _lateness(seconds, lambda: pool.call(detector.detect, frame))
    finally:
        pool.shutdown()
    a, b = _ms(idle), _ms(busy)
    print(f"\nevent-loop lag of a {TICK_HZ:.0f} Hz task, {seconds:.0f} s each "
          f"({n} inferences on the worker thread meanwhile):")
    print(f"  {'ms late':>8} {'idle':>9} {'inference':>10} {'ratio':>7}")
    for key in ("mean", "p50", "p90", "max"):  # (min lateness is ~0 either way)
        ratio = b[key] / a[key] if a[key] > 1e-6 else float("inf")
        print(f"  {key:>8} {a[key]:>9.3f} {b[key]:>10.3f} {ratio:>7.1f}x")
    over = sum(x > 0.02 for x in busy)
    print(f"  ticks later than one period (20 ms): idle {sum(x > 0.02 for x in idle)}, "
          f"during inference {over} of {len(busy)}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--full-frames", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--weights", default=None,
                        help="checkpoint for the shipped model (default: the packaged one "
                        "if present, else untrained; 'none' forces untrained)")
    parser.add_argument("--skip-full", action="store_true")
    parser.add_argument("--lag-s", type=float, default=3.0)
    parser.add_argument("--spin", action="store_true",
                        help="OMP_WAIT_POLICY=ACTIVE: OpenMP threads spin while they "
                        "wait (libgomp's default behaves alike on a busy CPU)")
    args = parser.parse_args()
    if args.spin:
        os.environ["OMP_WAIT_POLICY"] = "ACTIVE"
    print(f"host: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; "
          f"torch threads {args.threads}; OMP_WAIT_POLICY "
          f"{os.environ.get('OMP_WAIT_POLICY', 'PASSIVE (set by the detector)')}")
    frames = _frames(8)
    shipped_cfg = _shipped_config(args.threads, _shipped_weights(args.weights))
    detector, shipped = time_detector("shipped model", shipped_cfg, frames, args.frames, 3)
    import torch  # already loaded by the detector; only for the report line

    print(f"  torch {torch.__version__}, intra-op threads {torch.get_num_threads()}")
    verdict = "met" if shipped["fps"] >= TARGET_FPS else "NOT met"
    print(f"  target {TARGET_FPS:.0f} FPS on {args.threads} threads: {verdict}")
    asyncio.run(loop_lag(detector, frames[0], args.lag_s))
    del detector
    if not args.skip_full:
        _, full = time_detector("paper's full-width VGG16", _full_config(args.threads), frames,
                                args.full_frames, 1)
        print(f"  {full['mean'] / shipped['mean']:.0f}x the shipped model's time per frame")
    print(f"\nload average at the end {os.getloadavg()[0]:.2f} "
          "(other work on this machine inflates every number above)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
