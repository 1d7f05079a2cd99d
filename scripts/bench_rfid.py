"""RFID benchmark: the real MFRC522 driver and the daemon's polling task, against the
register-level emulator (tests/fakes/mfrc522_emulator.py).

Prints SPI transactions and bytes per successful tag read, the emulated bus time per read
(at the configured SPI clock, from the emulator's virtual clock), and the poll-to-publish
latency of the RfidPoller task running the driver on its own worker thread (host time: the
Python cost of one poll, which on a Pi adds to the bus time).

    .venv/bin/python scripts/bench_rfid.py [--polls 500]
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from alpha_n_daemon.drivers.mfrc522 import Mfrc522Reader  # noqa: E402
from alpha_n_daemon.rfid.config import RfidConfig  # noqa: E402
from alpha_n_daemon.rfid.payload import encode_payload  # noqa: E402
from alpha_n_daemon.runtime.bus import Bus  # noqa: E402
from alpha_n_daemon.runtime.logging import (
    MissionContext,  # noqa: E402
    configure_logging,  # noqa: E402
)
from alpha_n_daemon.runtime.workers import ThreadWorker  # noqa: E402
from alpha_n_daemon.tasks.rfid import RfidPoller  # noqa: E402
from tests.fakes.mfrc522_emulator import MifareClassicCard, make_rig  # noqa: E402


async def bench(polls: int) -> dict[str, float]:
    card = MifareClassicCard(bytes.fromhex("DEADBEEF"), blocks={4: encode_payload("E", "01-10-11")})
    rig = make_rig(card)
    cfg = RfidConfig(driver="mfrc522", debounce_s=0.0, poll_period_s=0.001)
    reader = Mfrc522Reader(rig.spi, rig.gpio, reset_pin=cfg.reset_pin, sleep=rig.clock.sleep)
    worker = ThreadWorker("rfid")
    poller = RfidPoller(reader, worker, cfg, Bus())
    await poller.poll_once(0.0)  # first read: fills the driver's CRC cache
    poller.bus.tag_reads.drain()
    first = reader.stats.snapshot()
    bus_t0 = rig.clock.now
    host = []
    loop = asyncio.get_running_loop()
    for _ in range(polls):
        started = loop.time()
        event = await poller.poll_once(started)
        host.append(poller.latency_s[-1] if event is not None else float("nan"))
        poller.bus.tag_reads.drain()
    stats = reader.stats
    reads = stats.tag_reads - first.tag_reads
    worker.shutdown()
    lat = np.array(host) * 1e3
    return {
        "reads": reads,
        "first_read_transactions": first.spi_transactions,
        "first_read_bytes": first.spi_bytes,
        "transactions_per_read": (stats.spi_transactions - first.spi_transactions) / reads,
        "bytes_per_read": (stats.spi_bytes - first.spi_bytes) / reads,
        "bus_ms_per_read": (rig.clock.now - bus_t0) / reads * 1e3,
        "poll_to_publish_p50_ms": float(np.nanpercentile(lat, 50)),
        "poll_to_publish_p99_ms": float(np.nanpercentile(lat, 99)),
    }


def main() -> None:
    configure_logging("console", MissionContext(), "warning", stream=sys.stderr)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--polls", type=int, default=500)
    args = parser.parse_args()
    t0 = time.perf_counter()
    r = asyncio.run(bench(args.polls))
    print(f"RFID benchmark: {r['reads']} reads of a resting tag (driver + emulator, 1 MHz SPI)")
    print(f"  first read          {r['first_read_transactions']:6d} SPI transactions, "
          f"{r['first_read_bytes']:5d} bytes")
    print(f"  each read after it  {r['transactions_per_read']:6.1f} SPI transactions, "
          f"{r['bytes_per_read']:5.1f} bytes, {r['bus_ms_per_read']:.2f} ms emulated bus time")
    print(f"  poll -> publish     p50 {r['poll_to_publish_p50_ms']:.2f} ms, "
          f"p99 {r['poll_to_publish_p99_ms']:.2f} ms (host, worker thread)")
    print(f"  ({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
