"""Wheels and gyro measure every in-place turn twice: their disagreement is learned as the
track error against the gyro's scale error."""

from __future__ import annotations

import math

from alpha_n_daemon.localization.config import LocalizationConfig
from alpha_n_daemon.localization.pose_filter import EB, KG, GyroModel, PoseFilter
from alpha_n_daemon.messages import Pose

MPC = 0.0001
TRACK = 0.15
GYRO = GyroModel(noise_density=math.radians(0.005), bias_walk=math.radians(0.002),
                 bias_sigma=math.radians(0.05), scale_sigma=0.03)


def spin_in_place(track_error: float, gyro_scale_error: float, turns: int,
                  compare: bool = True) -> PoseFilter:
    """Quarter turns left and right, alternately, with a moment still between them."""
    cfg = LocalizationConfig(compare_turns=compare, track_sigma=0.03)
    f = PoseFilter(Pose(0.0, 0.0, 0.0, 0.0), cfg, MPC, TRACK, gyro=GYRO)
    t, left, right, yaw = 0.0, 0, 0, 0.0
    f.update(0, 0, t, (0.0, t))
    for k in range(turns):
        sign = 1 if k % 2 == 0 else -1
        counts = round(math.pi / 2 * TRACK / 2 / MPC / 50)
        for _ in range(50):  # the turn, in 50 steps of 20 ms
            left -= sign * counts
            right += sign * counts
            yaw += sign * 2 * counts * MPC / (TRACK * (1 + track_error))  # the true turn
            t += 0.02
            f.update(left, right, t, (yaw * (1 + gyro_scale_error), t))
        for _ in range(10):  # still: the turn is over
            t += 0.02
            f.update(left, right, t, (yaw * (1 + gyro_scale_error), t))
    return f


def test_opposite_errors_are_both_found_from_turns_alone() -> None:
    f = spin_in_place(track_error=0.01, gyro_scale_error=-0.01, turns=8)
    # the wheels overstate each turn by 1% and the gyro understates it by 1%: the 2%
    # disagreement is shared out by the priors (equal here): each is found
    assert abs(f.x[KG] - (-0.01)) < 0.003
    assert abs(f.x[EB] - 0.01) < 0.003


def test_without_the_comparison_turns_alone_teach_nothing() -> None:
    f = spin_in_place(track_error=0.01, gyro_scale_error=-0.01, turns=8, compare=False)
    assert abs(f.x[KG]) < 1e-4 and abs(f.x[EB]) < 1e-4


def test_errors_of_the_same_sign_cannot_be_told_from_turns() -> None:
    # both overstate every turn alike: wheels and gyro agree, and nothing is learned (the
    # tag fixes have to find these)
    f = spin_in_place(track_error=0.01, gyro_scale_error=0.01, turns=8)
    assert abs(f.x[KG]) < 0.002 and abs(f.x[EB]) < 0.002
