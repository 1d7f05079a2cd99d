"""Detector benchmark: per-frame latency, FPS and the convolutions' share of the frame on
this CPU, and the detector on its worker thread beside an event loop that measures its lag.

1. Frames: the shipped model (`[detector]` defaults; its weights when
   `alpha_n_daemon/models/` has them, else the same network freshly initialised: the cost
   is the same, except that an untrained network's proposals and detections are random)
   through `LiveDetector` exactly as the daemon runs it (frame -> boxes -> sightings), on
   rendered 320 x 240 corridor frames, with `--threads` torch threads, back to back on the
   main thread. Per frame: the whole frame and, timed inside that very frame (`StageClock`),
   its stages: pre-processing, the VGG16 backbone (conv1_1 .. conv5_3 with its pools: "the
   convolutions"), the RPN head (its 3x3 and 1x1 convolutions), proposals (decoding, top-k,
   NMS), RoI pooling, the RoI head (fc6, fc7, outputs), post-processing (per-class boxes and
   NMS), sightings (boxes -> floor distances). Reported: p50 / p95 / mean frame time, FPS
   (1 / mean), the backbone's share of the frame time (per frame, median), and the median
   of each stage.
2. Live: an asyncio loop runs a 50 Hz periodic task (20 ms ticks, the speed loop's rate)
   that records how late each tick fires, first idle, then while the detector runs back to
   back on a `ThreadWorker` (the camera task's path: `await worker.call(detector.detect,
   frame)`). Reported side by side: the loop's lag p50 / p99 / max idle and during
   inference, and the detector's FPS and frame time on the worker meanwhile.
   `--free-space` runs the class-agnostic free-space check (`detection.free_space`, the
   path test's corridor: 0.20 m half width, 3 m from the reference point) on each frame
   after the detector, in the same worker call, so the FPS is the two together, as the
   camera task runs them; `--extra MODULE:FUNCTION` calls any FUNCTION(frame) likewise.
3. The paper's full-width VGG16 (width 1.0, no batch norm, 600 px input, fc 4096), a few
   frames, for scale (`--skip-full` leaves it out).

    .venv/bin/python scripts/bench_detector.py [--frames 40] [--threads 2] [--lag-s 4]
        [--weights PATH|builtin|none] [--skip-full] [--full-frames 2] [--spin]
        [--free-space | --extra MODULE:FUNCTION]

Before/after in one run, interleaved (the machine is shared, so a baseline measured at
another time says little): `--baseline DIR` takes a second source tree (an export of the
commit before, say `git archive HEAD | tar -x -C /tmp/base`), and runs phases 1 and 2
`--rounds` times in fresh processes alternating baseline, this tree, baseline, ...; it
prints each round and a table of medians over the rounds with after/before ratios.

Torch is imported only after the detector's thread set-up (OMP_WAIT_POLICY=PASSIVE unless
`--spin`), as in the daemon; the timings are host CPU timings, not a Raspberry Pi's.
"""

from __future__ import annotations

import argparse
import asyncio
import importlib
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve()


def _source_root(argv: list[str]) -> Path:
    """The tree whose package is measured: --src DIR (a baseline's child process), else ours."""
    if "--src" in argv:
        return Path(argv[argv.index("--src") + 1]).resolve()
    return HERE.parents[1]


sys.path.insert(0, str(_source_root(sys.argv)))

from alpha_n_daemon.detection.config import DetectorConfig  # noqa: E402
from alpha_n_daemon.detection.live_detector import LiveDetector  # noqa: E402
from alpha_n_daemon.detection.training.synth import SyntheticDataset  # noqa: E402
from alpha_n_daemon.perception.camera_section import CameraSection  # noqa: E402
from alpha_n_daemon.runtime.workers import ThreadWorker  # noqa: E402

TARGET_FPS = 17.0  # the detector alone, leaving room for the free-space check
TARGET_FPS_WITH_FREE_SPACE = 15.0  # detector and free-space check together (issue #13)
TARGET_SHARE = 0.60  # the convolutions' share of the frame time
TICK_HZ = 50.0


def _frames(n: int) -> list[np.ndarray]:
    """Corridor scenes as the robot's camera sees them (obstacles in most of them)."""
    ds = SyntheticDataset(max(n, 1), seed=11)
    return [ds.frame(i).image for i in range(n)]


def _shipped_weights(arg: str | None) -> str | None:
    if arg is not None:
        return None if arg.lower() == "none" else arg
    path = _source_root(sys.argv) / "alpha_n_daemon" / "models" / "detector.pt"
    return "builtin" if path.exists() else None


def _full_config(threads: int) -> DetectorConfig:
    fields: dict[str, object] = {"width_multiplier": 1.0, "input_size": 600, "fc_width": 4096,
                                 "torch_threads": threads, "weights": None}
    if "batch_norm" in DetectorConfig.model_fields:
        fields["batch_norm"] = False  # the paper's VGG16 has none
    return DetectorConfig(**fields)


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def _summary_ms(seconds: list[float]) -> dict[str, float]:
    ms = [1e3 * v for v in seconds]
    mean = float(np.mean(ms))
    return {"mean": mean, "p50": _pct(ms, 50), "p95": _pct(ms, 95), "p99": _pct(ms, 99),
            "max": max(ms), "fps": 1e3 / mean}


class StageClock:
    """Times the stages of each frame: forward hooks on the backbone, the RPN head and the
    RoI head (the modules the model runs at inference: its copies,
    `FasterRCNN.inference_modules`, where the model has them, else the model's own); timing
    wrappers around the model module's `preprocess`, `generate_proposals` (and the RPN's
    `nms` inside it), `roi_pool`, `FasterRCNN._postprocess` and the detector's
    `sightings`. They exist in the baseline's tree too. Wrapping is per process: make one
    clock."""

    #: (key, what it is), in the order of a frame; "nms" is part of "proposals"
    STAGES = (("preprocess", "pre-processing"), ("backbone", "backbone"),
              ("rpn", "RPN head"), ("proposals", "proposals"), ("nms", "of which NMS"),
              ("roi_pool", "RoI pooling"), ("roi_head", "RoI head"),
              ("postprocess", "post-processing"), ("sightings", "sightings"))

    def __init__(self, detector: LiveDetector):
        from alpha_n_daemon.detection import model as model_module
        from alpha_n_daemon.detection import rpn as rpn_module

        model: Any = detector.model
        backbone, rpn, head = (model.inference_modules() if hasattr(model, "inference_modules")
                               else (model.backbone, model.rpn, model.roi_head))
        self.frame: dict[str, float] = {}
        self._start: dict[str, float] = {}
        for name, module in (("backbone", backbone), ("rpn", rpn),
                             ("roi_head", head)):
            module.register_forward_pre_hook(self._pre(name))
            module.register_forward_hook(self._post(name))
        for owner, attr, name in ((model_module, "preprocess", "preprocess"),
                                  (model_module, "generate_proposals", "proposals"),
                                  (rpn_module, "nms", "nms"),
                                  (model_module, "roi_pool", "roi_pool"),
                                  (type(model), "_postprocess", "postprocess"),
                                  (detector, "sightings", "sightings")):
            setattr(owner, attr, self._timed(getattr(owner, attr), name))

    def _pre(self, name: str) -> Callable[..., None]:
        def hook(*_: Any) -> None:
            self._start[name] = time.perf_counter()
        return hook

    def _post(self, name: str) -> Callable[..., None]:
        def hook(*_: Any) -> None:
            self.frame[name] = self.frame.get(name, 0.0) + time.perf_counter() - self._start[name]
        return hook

    def _timed(self, fn: Callable[..., Any], name: str) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.frame[name] = self.frame.get(name, 0.0) + time.perf_counter() - start
        return timed

    def take(self) -> dict[str, float]:
        out, self.frame = self.frame, {}
        return out


def frames_phase(detector: LiveDetector, frames: list[np.ndarray], n: int,
                 warmup: int) -> dict[str, Any]:
    for i in range(warmup):
        detector.detect(frames[i % len(frames)])
    clock = StageClock(detector)
    detector.detect(frames[0])  # (the hooks' first call)
    clock.take()
    totals: list[float] = []
    parts: dict[str, list[float]] = {k: [] for k, _ in (*StageClock.STAGES, ("other", ""))}
    found = 0
    for i in range(n):
        start = time.perf_counter()
        found += len(detector.detect(frames[i % len(frames)]))
        total = time.perf_counter() - start
        stage = clock.take()
        totals.append(total)
        for k, _ in StageClock.STAGES:
            parts[k].append(stage.get(k, 0.0))
        parts["other"].append(total - sum(v for k, v in stage.items() if k != "nms"))
    return {"frame": _summary_ms(totals),
            "parts_ms": {k: 1e3 * statistics.median(v) for k, v in parts.items()},
            "conv_share": statistics.median(b / t for b, t in zip(parts["backbone"], totals)),
            "conv_share_with_rpn": statistics.median(
                (b + r) / t for b, r, t in zip(parts["backbone"], parts["rpn"], totals)),
            "sightings_per_frame": found / n}


def op_profile(detector: LiveDetector, frames: list[np.ndarray], n: int, rows: int = 15) -> str:
    """torch.profiler over n frames: the operators by self CPU time, per frame."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for i in range(n):
            detector.detect(frames[i % len(frames)])
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in events)
    lines = [f"  operators by self CPU time, {n} frames (profiler overhead included): "
             f"{total / 1e3 / n:.1f} ms per frame", f"  {'operator':<34} {'ms/frame':>9} "
             f"{'%':>6} {'calls/frame':>12}"]
    for e in events[:rows]:
        lines.append(f"  {e.key:<34} {e.self_cpu_time_total / 1e3 / n:>9.2f} "
                     f"{100 * e.self_cpu_time_total / total:>6.1f} {e.count / n:>12.1f}")
    return "\n".join(lines)


def _load_extra(spec: str | None, free_space: bool = False
                ) -> Callable[[np.ndarray], Any] | None:
    if free_space:
        from alpha_n_daemon.detection.free_space import FreeSpaceChecker

        camera = CameraSection().geometry()
        checker = FreeSpaceChecker(camera, 0.20, 3.0 - camera.forward_offset_m)
        return checker.check
    if not spec:
        return None
    module, _, name = spec.partition(":")
    fn = getattr(importlib.import_module(module), name)
    if not callable(fn):
        raise SystemExit(f"--extra {spec}: not callable")
    return fn  # type: ignore[no-any-return]


async def _lateness(seconds: float, busy: Callable[[], Any] | None = None
                    ) -> tuple[list[float], int, float]:
    """Lateness of each 50 Hz tick over `seconds`; `busy()` (awaited back to back) runs
    meanwhile if given. (lateness list, busy calls completed, seconds they took)."""
    loop = asyncio.get_running_loop()
    late: list[float] = []
    stop = loop.time() + seconds
    done = 0
    busy_s = 0.0

    async def ticker() -> None:
        due = loop.time()
        while due < stop:
            due += 1.0 / TICK_HZ
            await asyncio.sleep(max(0.0, due - loop.time()))
            late.append(max(0.0, loop.time() - due))

    async def worker() -> None:
        nonlocal done, busy_s
        assert busy is not None
        t0 = loop.time()
        while loop.time() < stop:
            await busy()
            done += 1
        busy_s = loop.time() - t0

    tasks = [ticker()] + ([worker()] if busy is not None else [])
    await asyncio.gather(*tasks)
    return late, done, busy_s


async def live_phase(detector: LiveDetector, frames: list[np.ndarray], seconds: float,
                     extra: Callable[[np.ndarray], Any] | None) -> dict[str, Any]:
    idle, _, _ = await _lateness(seconds)
    pool = ThreadWorker("detector")
    on_worker: list[float] = []
    extra_s: list[float] = []
    count = 0

    def one_frame() -> None:
        nonlocal count
        frame = frames[count % len(frames)]
        count += 1
        start = time.perf_counter()
        detector.detect(frame)
        mid = time.perf_counter()
        if extra is not None:
            extra(frame)
        end = time.perf_counter()
        on_worker.append(end - start)
        extra_s.append(end - mid)

    try:
        busy, n, busy_s = await _lateness(seconds, lambda: pool.call(one_frame))
    finally:
        pool.shutdown()
    lag = {name: {"p50": 1e3 * _pct(v, 50), "p99": 1e3 * _pct(v, 99), "max": 1e3 * max(v),
                  "late_ticks": sum(x > 1.0 / TICK_HZ for x in v), "ticks": len(v)}
           for name, v in (("idle", idle), ("inference", busy))}
    return {"lag_ms": lag, "frames": n, "fps": n / busy_s if busy_s > 0 else float("nan"),
            "frame": _summary_ms(on_worker),
            "extra_ms": 1e3 * statistics.median(extra_s) if extra is not None else None}


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Phases 1 and 2 on the shipped model (this process's source tree)."""
    cfg = DetectorConfig(torch_threads=args.threads, weights=_shipped_weights(args.weights))
    t0 = time.perf_counter()
    detector = LiveDetector.from_config(cfg, CameraSection())  # (torch's threads set first)
    build_s = time.perf_counter() - t0
    import torch  # loaded by now, after the thread set-up
    frames = _frames(8)
    result = frames_phase(detector, frames, args.frames, 3)
    if args.profile:
        result["op_profile"] = op_profile(detector, frames, args.profile)
    extra = _load_extra(args.extra, args.free_space)
    result["live"] = asyncio.run(live_phase(detector, frames, args.lag_s, extra))
    result.update(build_s=build_s, weights=cfg.weights or "untrained",
                  params=sum(p.numel() for p in detector.model.parameters()),
                  torch=torch.__version__, intra_op_threads=torch.get_num_threads(),
                  load_average=os.getloadavg()[0])
    return result


def print_measurement(name: str, cfg: DetectorConfig, r: dict[str, Any], threads: int,
                      extra_name: str) -> None:
    f, p = r["frame"], r["parts_ms"]
    print(f"\n{name}: width {cfg.width_multiplier}, input {cfg.input_size} px, fc "
          f"{cfg.fc_width}, {r['params'] / 1e6:.1f} M parameters, weights {r['weights']}, "
          f"built in {r['build_s']:.1f} s; torch {r['torch']}, "
          f"intra-op threads {r['intra_op_threads']}")
    print(f"  frames on the main thread: p50 {f['p50']:.1f} ms, p95 {f['p95']:.1f}, "
          f"mean {f['mean']:.1f} -> {f['fps']:.1f} FPS "
          f"({r['sightings_per_frame']:.1f} obstacle sightings per frame)")
    print("  per frame (median, ms): " + ", ".join(
        f"{label} {p[k]:.1f}" for k, label in (*StageClock.STAGES, ("other", "other"))))
    print(f"  the convolutions' share of the frame time: {100 * r['conv_share']:.0f}% "
          f"(with the RPN head's {100 * r['conv_share_with_rpn']:.0f}%; "
          f"target >= {100 * TARGET_SHARE:.0f}%)")
    if "op_profile" in r:
        print(r["op_profile"])
    live = r["live"]
    lf, idle, busy = live["frame"], live["lag_ms"]["idle"], live["lag_ms"]["inference"]
    extra = (f", of which the {extra_name} {live['extra_ms']:.1f} ms"
             if live["extra_ms"] is not None else "")
    print(f"\n  live: {live['frames']} frames on the detector's worker thread beside a "
          f"{TICK_HZ:.0f} Hz asyncio task: {live['fps']:.1f} FPS, frame p50 {lf['p50']:.1f} ms,"
          f" p95 {lf['p95']:.1f}{extra}")
    print(f"  {'loop lag, ms':>14} {'idle':>8} {'inference':>10}")
    for key in ("p50", "p99", "max"):
        print(f"  {key:>14} {idle[key]:>8.2f} {busy[key]:>10.2f}")
    print(f"  ticks later than one period (20 ms): idle {idle['late_ticks']} of "
          f"{idle['ticks']}, during inference {busy['late_ticks']} of {busy['ticks']}")
    target = TARGET_FPS_WITH_FREE_SPACE if live["extra_ms"] is not None else TARGET_FPS
    verdict = "met" if live["fps"] >= target else "NOT met"
    print(f"  target {target:.0f} FPS live on {threads} threads: {verdict}")


def time_full(frames: list[np.ndarray], n: int, threads: int, shipped_mean_ms: float) -> None:
    cfg = _full_config(threads)
    detector = LiveDetector.from_config(cfg, CameraSection())
    detector.detect(frames[0])
    times = []
    for i in range(n):
        start = time.perf_counter()
        detector.detect(frames[i % len(frames)])
        times.append(time.perf_counter() - start)
    s = _summary_ms(times)
    print(f"\npaper's full-width VGG16 (width 1.0, input 600 px, fc 4096, untrained): "
          f"{n} frames, mean {s['mean']:.0f} ms ({s['fps']:.2f} FPS), "
          f"{s['mean'] / shipped_mean_ms:.0f}x the shipped model's")


# ---------------------------------------------------------------------- before/after
def _part(key: str) -> Callable[[dict[str, Any]], float]:
    return lambda r: float(r["parts_ms"][key])


ROWS: list[tuple[str, Callable[[dict[str, Any]], float], str]] = [
    ("frame p50, ms", lambda r: r["frame"]["p50"], "{:.1f}"),
    ("frame p95, ms", lambda r: r["frame"]["p95"], "{:.1f}"),
    ("FPS (main thread)", lambda r: r["frame"]["fps"], "{:.1f}"),
    ("backbone, ms", lambda r: r["parts_ms"]["backbone"], "{:.1f}"),
    *((f"  {label}, ms", _part(key), "{:.2f}")
      for key, label in (*StageClock.STAGES[:1], *StageClock.STAGES[2:], ("other", "other"))),
    ("not backbone, ms", lambda r: r["frame"]["p50"] - r["parts_ms"]["backbone"], "{:.1f}"),
    ("conv share, %", lambda r: 100 * r["conv_share"], "{:.0f}"),
    ("live FPS (worker)", lambda r: r["live"]["fps"], "{:.1f}"),
    ("live frame p50, ms", lambda r: r["live"]["frame"]["p50"], "{:.1f}"),
    ("live frame p95, ms", lambda r: r["live"]["frame"]["p95"], "{:.1f}"),
    ("loop lag p50, ms", lambda r: r["live"]["lag_ms"]["inference"]["p50"], "{:.2f}"),
    ("loop lag p99, ms", lambda r: r["live"]["lag_ms"]["inference"]["p99"], "{:.2f}"),
    ("loop lag max, ms", lambda r: r["live"]["lag_ms"]["inference"]["max"], "{:.2f}"),
    ("idle lag p99, ms", lambda r: r["live"]["lag_ms"]["idle"]["p99"], "{:.2f}"),
]


def _child(args: argparse.Namespace, src: Path) -> dict[str, Any]:
    cmd = [sys.executable, str(HERE), "--json", "--src", str(src), "--frames",
           str(args.frames), "--threads", str(args.threads), "--lag-s", str(args.lag_s)]
    if args.weights is not None:
        cmd += ["--weights", args.weights]
    if args.spin:
        cmd.append("--spin")
    if args.extra:
        cmd += ["--extra", args.extra]
    if args.free_space:
        cmd.append("--free-space")
    if args.profile:
        cmd += ["--profile", str(args.profile)]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=src)
    if done.returncode:
        raise SystemExit(f"{' '.join(cmd)}: exit {done.returncode}\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def compare(args: argparse.Namespace) -> int:
    base, ours = Path(args.baseline).resolve(), HERE.parents[1]
    runs: dict[str, list[dict[str, Any]]] = {"before": [], "after": []}
    print(f"before: {base}\nafter:  {ours}\n{args.rounds} rounds, each before then after, "
          f"fresh processes; {args.frames} frames + {args.lag_s:g} s live each; "
          f"{args.threads} torch threads")
    for i in range(args.rounds):
        for label, src in (("before", base), ("after", ours)):
            r = _child(args, src)
            runs[label].append(r)
            print(f"  round {i + 1} {label:>6}: p50 {r['frame']['p50']:6.1f} ms, "
                  f"p95 {r['frame']['p95']:6.1f}, backbone {r['parts_ms']['backbone']:5.1f}, "
                  f"conv share {100 * r['conv_share']:3.0f}%, live {r['live']['fps']:5.1f} FPS, "
                  f"lag p99 {r['live']['lag_ms']['inference']['p99']:5.2f} ms, "
                  f"{r['live']['lag_ms']['inference']['late_ticks']} ticks a period late "
                  f"(load {r['load_average']:.2f})")
    for label in ("before", "after"):
        if "op_profile" in runs[label][-1]:
            print(f"\n{label}, last round:\n{runs[label][-1]['op_profile']}")
    print(f"\nmedians over {args.rounds} rounds:")
    print(f"  {'':<20} {'before':>9} {'after':>9} {'after/before':>13}")
    for name, get, fmt in ROWS:
        b = statistics.median(get(r) for r in runs["before"])
        a = statistics.median(get(r) for r in runs["after"])
        ratio = f"{a / b:.2f}x" if b else "-"
        print(f"  {name:<20} {fmt.format(b):>9} {fmt.format(a):>9} {ratio:>13}")
    # ratios within each round (the rounds' conditions differ; a round's pair shares them)
    speedups = [b["frame"]["p50"] / a["frame"]["p50"]
                for b, a in zip(runs["before"], runs["after"])]
    print(f"  p50 speed-up per round: {', '.join(f'{s:.2f}x' for s in speedups)}")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--full-frames", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--weights", default=None,
                        help="checkpoint for the shipped model (default: the packaged one "
                        "if present, else untrained; 'none' forces untrained)")
    parser.add_argument("--skip-full", action="store_true")
    parser.add_argument("--lag-s", type=float, default=4.0,
                        help="seconds of each live phase (idle, then inference)")
    parser.add_argument("--profile", type=int, default=0, metavar="N",
                        help="also print torch.profiler's operator table over N frames")
    parser.add_argument("--free-space", action="store_true",
                        help="also run the free-space check on each frame in the live phase")
    parser.add_argument("--extra", default=None, metavar="MODULE:FUNCTION",
                        help="also call FUNCTION(frame) after each detection in the live "
                        "phase (e.g. a free-space check)")
    parser.add_argument("--spin", action="store_true",
                        help="OMP_WAIT_POLICY=ACTIVE: OpenMP threads spin while they "
                        "wait (libgomp's default behaves alike on a busy CPU)")
    parser.add_argument("--baseline", metavar="DIR", default=None,
                        help="a second source tree: before/after, interleaved (see above)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--src", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.spin:
        os.environ["OMP_WAIT_POLICY"] = "ACTIVE"
    if args.baseline:
        return compare(args)
    if args.json:
        print(json.dumps(measure(args)))
        return 0
    print(f"host: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; "
          f"torch threads {args.threads}; OMP_WAIT_POLICY "
          f"{os.environ.get('OMP_WAIT_POLICY', 'PASSIVE (set by the detector)')}")
    r = measure(args)
    cfg = DetectorConfig(torch_threads=args.threads, weights=_shipped_weights(args.weights))
    extra_name = "free-space check" if args.free_space else "extra call"
    print_measurement("shipped model", cfg, r, args.threads, extra_name)
    if not args.skip_full:
        time_full(_frames(2), args.full_frames, args.threads, r["frame"]["mean"])
    print(f"\nload average at the end {os.getloadavg()[0]:.2f} "
          "(other work on this machine inflates every number above)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
