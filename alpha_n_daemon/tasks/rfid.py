"""RFID polling: poll the reader on its own worker, decode, debounce, publish tag reads.

Transient reader errors (collisions, CRC errors, timeouts, NAKs) are counted and survived;
a reader that stops answering altogether is a fault. A tag resting in the field is
published once per `debounce_s`, so a robot waiting on a tag does not flood the bus.

Every poll also follows which tag is in the field: when one leaves it (`EXIT_POLLS` polls in
a row without it), its pass is published with the polls that bracket its entry and its exit
(`TagPass`), from which the localizer measures where the reader crossed the field's edge.
"""

from __future__ import annotations

import asyncio
from collections import Counter
from dataclasses import dataclass

import structlog

from alpha_n_daemon.drivers.base import RfidReader, TagRead, TransientDriverError
from alpha_n_daemon.messages import TagEvent, TagPass
from alpha_n_daemon.rfid.config import RfidConfig
from alpha_n_daemon.rfid.payload import NotAlphaNTagError, decode_payload
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.channels import ChannelFull
from alpha_n_daemon.runtime.workers import DeviceWorker

log = structlog.get_logger("rfid")

#: a tag not seen by this many polls in a row has left the field (one empty poll can be a
#: weak coupling at the field's edge)
EXIT_POLLS = 2


@dataclass
class _InField:
    node_id: str
    before_t: float | None  # the last poll before its first read that did not see it
    first_t: float
    last_t: float
    gone_t: float | None = None  # the first poll since last_t that did not see it
    missing: int = 0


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
        self._in_field: dict[str, _InField] = {}  # uid -> its pass so far
        self._last_poll_t: float | None = None
        self.passes_dropped = 0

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
            # nothing learned about the field this poll: passes neither grow nor end
            self.errors[type(exc).__name__] += 1
            log.debug("rfid_transient_error", error=str(exc), kind=type(exc).__name__)
            return None
        polled_t = loop.time()
        try:
            return await self._take(read, polled_t, started)
        finally:
            self._last_poll_t = polled_t

    async def _take(self, read: TagRead | None, polled_t: float,
                    started: float) -> TagEvent | None:
        loop = asyncio.get_running_loop()
        if read is None:
            self._follow_field(None, None, polled_t)
            return None
        uid = read.uid.hex().upper()
        if read.block is None:
            self._follow_field(None, None, polled_t)
            self._note_foreign(uid, "data block not readable")
            return None
        try:
            payload = decode_payload(read.block)
        except NotAlphaNTagError as exc:
            self._follow_field(None, None, polled_t)
            self._note_foreign(uid, str(exc))
            return None
        self._follow_field(uid, payload.node_id, polled_t)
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

    def _follow_field(self, uid: str | None, node_id: str | None, t: float) -> None:
        """This poll saw `uid` (None: no Alpha-N tag): extend its pass; end the passes of
        tags gone for EXIT_POLLS polls."""
        for other in [u for u in self._in_field if u != uid]:
            entry = self._in_field[other]
            entry.missing += 1
            if entry.gone_t is None:
                entry.gone_t = t
            if entry.missing >= EXIT_POLLS:
                del self._in_field[other]
                self._publish_pass(other, entry)
        if uid is None or node_id is None:
            return
        current = self._in_field.get(uid)
        if current is None:
            self._in_field[uid] = _InField(node_id, self._last_poll_t, t, t)
        else:  # seen again (after at most EXIT_POLLS - 1 empty polls: the same pass)
            current.last_t, current.gone_t, current.missing = t, None, 0

    def _publish_pass(self, uid: str, entry: _InField) -> None:
        assert entry.gone_t is not None
        event = TagPass(uid, entry.node_id, entry.before_t, entry.first_t, entry.last_t,
                        entry.gone_t)
        try:
            self.bus.tag_passes.publish_nowait(event)
        except ChannelFull:  # a pass only sharpens a fix the read already made
            self.passes_dropped += 1
            log.warning("tag_pass_dropped", node=entry.node_id,
                        detail="the localizer is not keeping up")

    def _note_foreign(self, uid: str, why: str) -> None:
        self.errors["foreign_tag"] += 1
        now = asyncio.get_running_loop().time()
        last = self._last_published.get(uid)
        if last is None or now - last >= self.cfg.debounce_s:
            self._last_published[uid] = now
            log.warning("not_an_alpha_n_tag", uid=uid, reason=why)
