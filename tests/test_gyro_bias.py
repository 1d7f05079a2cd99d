"""The gyro's bias is measured while the wheels stand still (a zero-rate update); a still
window whose gyro shows a turn after all (the end of a turn in a sample paired with the
first still wheel reading, or a push) is not taken as a bias."""

from __future__ import annotations

import math

from alpha_n_daemon.localization.config import LocalizationConfig
from alpha_n_daemon.localization.pose_filter import BG, PoseFilter
from alpha_n_daemon.messages import Pose
from tests.test_turn_comparison import GYRO, MPC, TRACK

BIAS = math.radians(0.02)  # rad/s


def stand_still(seconds: float, extra_angle_rad: float = 0.0) -> PoseFilter:
    """Still wheels; the gyro reads its bias, plus `extra_angle_rad` in the first 20 ms."""
    f = PoseFilter(Pose(0.0, 0.0, 0.0, 0.0), LocalizationConfig(), MPC, TRACK, gyro=GYRO)
    t, angle = 0.0, 0.0
    f.update(0, 0, t, (angle, t))
    for k in range(round(seconds / 0.02)):
        t += 0.02
        angle += BIAS * 0.02 + (extra_angle_rad if k == 0 else 0.0)
        f.update(0, 0, t, (angle, t))
    return f


def test_standing_still_measures_the_bias() -> None:
    f = stand_still(5.0)
    assert abs(float(f.x[BG]) - BIAS) < math.radians(0.005)


def test_a_turns_end_in_a_still_window_is_not_taken_for_a_bias() -> None:
    # 1.7 degrees in the first still reading: as a bias it would be 3.4 deg/s
    f = stand_still(5.0, extra_angle_rad=math.radians(1.7))
    assert abs(float(f.x[BG]) - BIAS) < math.radians(0.005)
