"""`alpha-n motors spin`: bench test of the motor driver and the speed loop (wheels off the
ground). Runs the same SpeedLoop task as the daemon at a constant target and reports, per
wheel, the settle time, the mean and max error over the last second and the final RPM."""

from __future__ import annotations

import argparse
import asyncio
import json

from alpha_n_daemon.commands import CommandError, add_config_argument, load_config_or_exit
from alpha_n_daemon.config import AlphaNConfig
from alpha_n_daemon.control.spin_analysis import spin_figures
from alpha_n_daemon.drivers.base import DriverError
from alpha_n_daemon.messages import WheelCommand
from alpha_n_daemon.planning import FloorMap
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.devices import DeviceSetupError, build_devices, build_motor_driver
from alpha_n_daemon.runtime.virtual_time import VirtualTimeLoop
from alpha_n_daemon.runtime.workers import ThreadWorker
from alpha_n_daemon.tasks.motor import SpeedLoop


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("motors", help="motor bench tools")
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    spin = actions.add_parser("spin", help="hold both wheels at an RPM and report how well")
    add_config_argument(spin)
    spin.add_argument("--rpm", type=float, default=200.0)
    spin.add_argument("--seconds", type=float, default=3.0)
    spin.add_argument("--json", action="store_true")
    spin.set_defaults(handler=run_spin)


def run_spin(args: argparse.Namespace) -> int:
    cfg = load_config_or_exit(args.config)
    if not 0 < abs(args.rpm) <= cfg.motors.max_rpm:
        raise CommandError(f"--rpm must be within the motors' max_rpm "
                           f"({cfg.motors.max_rpm:g}), got {args.rpm:g}")
    if not 1.0 < args.seconds <= 600:
        raise CommandError(f"--seconds must be more than 1 and at most 600, got {args.seconds:g}")
    simulated = cfg.motors.driver == "sim"
    try:
        with asyncio.Runner(loop_factory=VirtualTimeLoop if simulated else None) as runner:
            samples = runner.run(_spin(cfg, args.rpm, args.seconds, simulated))
    except (DriverError, DeviceSetupError) as exc:
        raise CommandError(f"motors: {exc}", code=1) from None
    figures = {side: spin_figures(samples["t"], samples[side], args.rpm).as_dict()
               for side in ("left", "right")}
    report: dict[str, object] = {**figures, "driver": cfg.motors.driver}
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"spin at {args.rpm:g} RPM for {args.seconds:g} s on the {cfg.motors.driver} driver")
    for side in ("left", "right"):
        f = figures[side]
        settle = "never" if f["settle_time_s"] is None else f"{f['settle_time_s']:.2f} s"
        print(f"  {side:5}  settle {settle:>8}  last 1 s: mean error {f['mean_error_rpm']:+.2f} "
              f"RPM, max {f['max_error_rpm']:.2f} RPM  final {f['final_rpm']:.1f} RPM")
    return 0


async def _spin(cfg: AlphaNConfig, rpm: float, seconds: float, simulated: bool):
    loop = asyncio.get_running_loop()
    if simulated:
        devices = build_devices(cfg, FloorMap.from_config(cfg.map), loop)
        driver, worker = devices.motors, devices.motor_worker
    else:
        worker = ThreadWorker("motors")
        try:
            driver = await worker.call(build_motor_driver, cfg)
        except BaseException:
            worker.shutdown()
            raise
    bus = Bus()
    speed_loop = SpeedLoop(driver, worker, cfg.motors, bus, cfg.runtime.loop_lag_warn_ms / 1e3)
    task = asyncio.create_task(speed_loop.run())
    samples: dict[str, list[float]] = {"t": [], "left": [], "right": []}
    start = loop.time()
    version = 0
    try:
        while loop.time() - start < seconds:
            bus.wheel_commands.publish(WheelCommand(rpm, rpm, loop.time()))
            wait = asyncio.ensure_future(bus.wheel_states.next_after(version))
            done, _ = await asyncio.wait({wait, task}, return_when=asyncio.FIRST_COMPLETED)
            if task in done:
                wait.cancel()
                task.result()  # raises the loop's fault (stall, dead link)
            state, version = wait.result()
            samples["t"].append(state.t - start)
            samples["left"].append(state.left_rpm)
            samples["right"].append(state.right_rpm)
    finally:
        task.cancel()
        try:
            await task
        except (asyncio.CancelledError, DriverError):
            pass
        await worker.call(driver.close)
        worker.shutdown()
    return samples
