"""Speed-loop timing benchmark: the loop's period error, idle and beside a busy detector.

The speed loop runs in a real-time event loop against the simulated motors; in the second
phase the Faster R-CNN runs inference back to back on a worker thread (as the camera task
does on the robot). The figure of merit is how far from its due time each period starts
(p50/p99/max of the size of the error: the loop aims its timer half a millisecond early to
centre asyncio's millisecond rounding, see `runtime.timing.timer_lead_s`); the busy/idle
ratio shows what inference costs the motor loop.
"""

from __future__ import annotations

import asyncio
import threading
import time
from dataclasses import dataclass

import numpy as np

from alpha_n_daemon.config import AlphaNConfig
from alpha_n_daemon.messages import WheelCommand
from alpha_n_daemon.planning import FloorMap
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.devices import build_devices
from alpha_n_daemon.runtime.timing import PeriodStats
from alpha_n_daemon.tasks.motor import SpeedLoop


@dataclass(frozen=True)
class LoopBenchResult:
    os_baseline: dict[str, float]  # a bare time.sleep loop: what the machine itself adds
    idle: dict[str, float]
    busy: dict[str, float]
    inferences: int
    inference_ms: float


async def speed_loop_phase(cfg: AlphaNConfig, seconds: float) -> dict[str, float]:
    """The speed loop on the simulated motors for `seconds` of this (real-time) loop, fed
    fresh commands as a live executor would; its period-error summary (PeriodStats)."""
    loop = asyncio.get_running_loop()
    devices = build_devices(cfg, FloorMap.from_config(cfg.map), loop)
    bus = Bus()
    speed_loop = SpeedLoop(devices.motors, devices.motor_worker, cfg.motors, bus,
                           lag_warn_s=1e9)  # measuring, not warning
    task = asyncio.create_task(speed_loop.run())
    end = loop.time() + seconds
    while loop.time() < end:  # a live executor: fresh commands every 50 ms
        bus.wheel_commands.publish(WheelCommand(150.0, 150.0, loop.time()))
        await asyncio.sleep(0.05)
    task.cancel()
    try:
        await task
    except asyncio.CancelledError:
        pass
    return speed_loop.stats.summary_ms()


def _busy_detector(stop: threading.Event, counter: list[float]) -> None:
    import time

    import torch

    from alpha_n_daemon.detection.config import DetectorConfig
    from alpha_n_daemon.detection.model import FasterRCNN

    cfg = DetectorConfig()
    model = FasterRCNN(cfg).eval()
    frame = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    with torch.inference_mode():
        while not stop.is_set():
            t0 = time.perf_counter()
            model.detect(frame)
            counter.append(time.perf_counter() - t0)


def _os_baseline(period_s: float, seconds: float) -> dict[str, float]:
    """Lateness of a plain time.sleep loop at the same rate: the scheduling noise of this
    machine, which no event loop can beat."""
    stats = PeriodStats()
    due = time.monotonic()
    end = due + seconds
    while due < end:
        due += period_s
        time.sleep(max(0.0, due - time.monotonic()))
        stats.add(time.monotonic() - due)
    return stats.summary_ms()


def run_loop_bench(cfg: AlphaNConfig, seconds: float) -> LoopBenchResult:
    from alpha_n_daemon.detection.threads import set_torch_threads

    set_torch_threads(1)  # one core for inference, one for everything else
    baseline = _os_baseline(1.0 / cfg.motors.speed_loop.rate_hz, seconds)
    idle = asyncio.run(speed_loop_phase(cfg, seconds))
    stop = threading.Event()
    times: list[float] = []
    worker = threading.Thread(target=_busy_detector, args=(stop, times), daemon=True)
    worker.start()
    try:
        busy = asyncio.run(speed_loop_phase(cfg, seconds))
    finally:
        stop.set()
        worker.join()
    return LoopBenchResult(baseline, idle, busy, len(times),
                           1e3 * float(np.median(times)) if times else 0.0)


def format_loop_result(r: LoopBenchResult, rate_hz: float) -> str:
    rows = [f"speed loop period error at {rate_hz:g} Hz (|start - due| per period, ms)",
            f"  {'':12}{'time.sleep':>12}{'loop idle':>12}{'loop busy':>12}"
            f"{'idle/base':>11}{'busy/idle':>11}"]
    for key in ("n", "p50_ms", "p99_ms", "max_ms"):
        b, a, c = r.os_baseline.get(key, 0), r.idle.get(key, 0), r.busy.get(key, 0)
        if key == "n":
            rows.append(f"  {'periods':12}{b:12d}{a:12d}{c:12d}")
            continue
        ratio1 = f"{a / b:11.2f}" if b > 0 else f"{'':11}"
        ratio2 = f"{c / a:11.2f}" if a > 0 else f"{'':11}"
        rows.append(f"  {key:12}{b:12.3f}{a:12.3f}{c:12.3f}{ratio1}{ratio2}")
    rows.append(f"  {'overruns':12}{r.os_baseline.get('overruns', 0):12d}"
                f"{r.idle.get('overruns', 0):12d}{r.busy.get('overruns', 0):12d}")
    rows.append(f"  time.sleep: a bare thread at the same rate (this machine's own noise); busy: "
                f"{r.inferences} detector inferences on a thread, median {r.inference_ms:.1f} ms")
    return "\n".join(rows)
