"""RFID polling: poll the reader on its own worker, decode, debounce, publish tag reads.

Transient reader errors (collisions, CRC errors, timeouts, NAKs) are counted and survived;
a reader that stops answering altogether is a fault. A tag resting in the field is
published once per `debounce_s`, so a robot waiting on a tag does not flood the bus.
"""

from __future__ import annotations

import asyncio
from collections import Counter

import structlog

from alpha_n_daemon.drivers.base import RfidReader, TransientDriverError
from alpha_n_daemon.messages import TagEvent
from alpha_n_daemon.rfid.config import RfidConfig
from alpha_n_daemon.rfid.payload import NotAlphaNTagError, decode_payload
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.workers import DeviceWorker

log = structlog.get_logger("rfid")


class RfidPoller:
    def __init__(self, reader: RfidReader, worker: DeviceWorker, cfg: RfidConfig, bus: Bus):
        self.reader = reader
        self.worker = worker
        self.cfg = cfg
        self.bus = bus
        self.errors: Counter[str] = Counter()
        self.polls = 0
        self.published = 0
        self.latency_s: list[float] = []  # poll start -> publish
        self._last_published: dict[str, float] = {}

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        due = loop.time()
        while True:
            due = max(due + self.cfg.poll_period_s, loop.time())
            await asyncio.sleep(due - loop.time())
            await self.poll_once(loop.time())

    async def poll_once(self, started: float) -> TagEvent | None:
        loop = asyncio.get_running_loop()
        self.polls += 1
        try:
            read = await self.worker.call(self.reader.poll)
        except TransientDriverError as exc:
            self.errors[type(exc).__name__] += 1
            log.debug("rfid_transient_error", error=str(exc), kind=type(exc).__name__)
            return None
        if read is None:
            return None
        uid = read.uid.hex().upper()
        if read.block is None:
            self._note_foreign(uid, "data block not readable")
            return None
        try:
            payload = decode_payload(read.block)
        except NotAlphaNTagError as exc:
            self._note_foreign(uid, str(exc))
            return None
        now = loop.time()
        last = self._last_published.get(uid)
        if last is not None and now - last < self.cfg.debounce_s:
            self._last_published[uid] = last
            return None
        self._last_published[uid] = now
        event = TagEvent(uid, payload.node_id, payload.code, now)
        await self.bus.tag_reads.publish(event)
        self.published += 1
        self.latency_s.append(loop.time() - started)
        log.debug("tag_read", uid=uid, node=payload.node_id, code=payload.code)
        return event

    def _note_foreign(self, uid: str, why: str) -> None:
        self.errors["foreign_tag"] += 1
        now = asyncio.get_running_loop().time()
        last = self._last_published.get(uid)
        if last is None or now - last >= self.cfg.debounce_s:
            self._last_published[uid] = now
            log.warning("not_an_alpha_n_tag", uid=uid, reason=why)
