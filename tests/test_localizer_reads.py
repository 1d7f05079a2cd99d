"""The localizer's handling of repeated reads: the RFID task re-publishes a tag that stays
in the field once per debounce period, and a slow pass (a side probe backing at 0.1 m/s)
lasts longer than that. Only a pass's first read is a fix; after the pass has ended (or
after more travel than any field is wide) a read is a new pass."""

from __future__ import annotations

from alpha_n_daemon.localization.config import LocalizationConfig
from alpha_n_daemon.messages import Pose, TagEvent, TagPass
from alpha_n_daemon.planning import FloorMap
from alpha_n_daemon.rfid.config import RfidConfig
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.tasks.localization import Localizer
from tests.sim.harness import config
from tests.test_mission_machine import line_floor

MPC = 0.0001  # metres per encoder count
TAG = "c0-1"  # the corridor tag 2 m along A-B


class Drive:
    """Straight along the corridor, the filter's wheels counted by hand."""

    def __init__(self, tag_passes: bool = True):
        cfg = config(line_floor(map={"tag_spacing_m": 2.0}))
        self.map = FloorMap.from_config(cfg.map)
        self.rfid = RfidConfig(read_range_m=0.06)
        tag_x, _ = self.map.tag_position_m(TAG)
        start = Pose(tag_x - 0.06, 0.0, 0.0, 0.0)  # the antenna at the field's edge
        self.loc = Localizer(Bus(), self.map, start, MPC, 0.15, self.rfid,
                             LocalizationConfig(tag_passes=tag_passes))
        self.counts, self.t = 0, 0.0
        self.loc.filter.update(0, 0, 0.0)

    def forward(self, metres: float) -> None:
        for _ in range(max(1, round(metres / 0.005))):
            self.counts += 50
            self.t += 0.05
            self.loc.filter.update(self.counts, self.counts, self.t)

    def read(self) -> str:
        return self.loc.observe(TagEvent("AB", TAG, None, self.t)).note

    def pass_ends(self) -> None:
        self.loc.observe_pass(TagPass("AB", TAG, self.t - 1.0, self.t - 0.9, self.t - 0.05,
                                      self.t))


def test_a_tag_republished_during_a_slow_pass_is_the_same_pass() -> None:
    drive = Drive()
    assert drive.read() != "same tag again"  # the first read is the fix
    drive.forward(0.04)  # 1 s later at 4 cm/s, still in the 6 cm field
    assert drive.read() == "same tag again"
    drive.forward(0.04)
    assert drive.read() == "same tag again"


def test_after_the_pass_has_ended_a_read_is_a_new_pass() -> None:
    drive = Drive()
    drive.read()
    drive.forward(0.1)
    drive.pass_ends()
    assert drive.read() != "same tag again"  # backed over it again (a side probe)


def test_a_read_farther_than_a_field_is_wide_is_a_new_pass() -> None:
    drive = Drive()
    drive.read()
    drive.forward(0.3)  # the pass's end was never reported
    assert drive.read() != "same tag again"
