"""Short-lived obstacle memory: merging, expiry, seen-free clearing, velocity tracking."""

from __future__ import annotations

import math

import numpy as np
import pytest

from alpha_n_daemon.navigation.config import ObstacleMemoryConfig
from alpha_n_daemon.navigation.obstacle_memory import ObstacleMemory

FOV = math.radians(60.0)


def test_nearby_sightings_merge_and_distant_ones_do_not():
    mem = ObstacleMemory(ObstacleMemoryConfig(merge_distance_m=0.3, position_alpha=0.5))
    mem.add((2.0, 0.0), 0.2, 0.0, "camera")
    mem.add((2.1, 0.0), 0.2, 0.1, "camera")  # same box seen again, a bit off
    mem.add((3.0, 0.0), 0.1, 0.1, "camera")  # another box
    obs = mem.obstacles(0.1)
    assert len(obs) == 2
    # the merged position moved half way (position_alpha) from the prediction to the sighting
    xs = sorted(obs[:, 0])
    assert xs[0] == pytest.approx(2.05, abs=1e-9)
    assert xs[1] == pytest.approx(3.0)
    merged = [i for i in mem.items if i.hits == 2]
    assert len(merged) == 1 and merged[0].sources == {"camera"}


def test_obstacles_expire_after_ttl():
    mem = ObstacleMemory(ObstacleMemoryConfig(ttl_s=2.0))
    mem.add((1.0, 1.0), 0.2, 0.0)
    mem.add((5.0, 1.0), 0.2, 1.5)
    assert len(mem.obstacles(2.0)) == 2
    left = mem.obstacles(2.01)
    assert len(left) == 1 and left[0, 0] == pytest.approx(5.0)
    assert len(mem.obstacles(3.6)) == 0


def test_seen_free_clears_after_consecutive_misses_only_inside_the_view():
    mem = ObstacleMemory(ObstacleMemoryConfig(clear_misses=2, ttl_s=10.0))
    mem.add((2.0, 0.0), 0.15, 0.0)  # straight ahead, in view
    mem.add((2.0, 2.0), 0.15, 0.0)  # 45 deg left: outside a 60 deg cone
    mem.add((6.0, 0.0), 0.15, 0.0)  # ahead but beyond range
    pose = (0.0, 0.0, 0.0)
    assert mem.clear_in_view(pose, FOV, 3.0, 0.1, np.zeros((0, 2))) == 0  # first miss
    assert len(mem) == 3
    assert mem.clear_in_view(pose, FOV, 3.0, 0.2, None) == 1  # second miss: dropped
    left = mem.obstacles(0.2)
    assert sorted(map(tuple, left[:, :2].round(6))) == [(2.0, 2.0), (6.0, 0.0)]


def test_a_sighting_resets_the_miss_count():
    mem = ObstacleMemory(ObstacleMemoryConfig(clear_misses=2))
    mem.add((2.0, 0.0), 0.15, 0.0)
    mem.clear_in_view((0.0, 0.0, 0.0), FOV, 3.0, 0.1, None)
    mem.add((2.0, 0.0), 0.15, 0.2)  # seen again
    mem.clear_in_view((0.0, 0.0, 0.0), FOV, 3.0, 0.2, np.array([[2.0, 0.0]]))
    mem.clear_in_view(
        (0.0, 0.0, 0.0), FOV, 3.0, 0.3, None
    )  # one miss since the sighting
    assert len(mem) == 1


def test_an_obstacle_hidden_behind_a_seen_one_is_kept():
    mem = ObstacleMemory(ObstacleMemoryConfig(clear_misses=1))
    mem.add((2.5, 0.0), 0.15, 0.0)  # remembered box
    mem.add((1.0, 0.05), 0.3, 0.5)  # a person now stands in front of it
    dropped = mem.clear_in_view(
        (0.0, 0.0, 0.0), FOV, 3.0, 0.5, np.array([[1.0, 0.05, 0.3]])
    )
    assert dropped == 0 and len(mem) == 2
    # the same box with nothing in front is cleared at once (clear_misses=1)
    mem2 = ObstacleMemory(ObstacleMemoryConfig(clear_misses=1))
    mem2.add((2.5, 0.0), 0.15, 0.0)
    assert (
        mem2.clear_in_view((0.0, 0.0, 0.0), FOV, 3.0, 0.5, np.array([[1.0, 1.5, 0.1]]))
        == 1
    )


def test_clearing_can_be_switched_off():
    mem = ObstacleMemory(
        ObstacleMemoryConfig(clear_when_seen_free=False, clear_misses=1)
    )
    mem.add((2.0, 0.0), 0.15, 0.0)
    for k in range(5):
        mem.clear_in_view((0.0, 0.0, 0.0), FOV, 3.0, 0.1 * (k + 1), None)
    assert len(mem) == 1


def test_walking_person_gets_its_velocity_and_coasts_out_of_view():
    cfg = ObstacleMemoryConfig(velocity_hold_s=1.0)
    mem = ObstacleMemory(cfg)
    vx, vy = 0.0, 0.6
    for k in range(20):
        t = 0.1 * k
        mem.add((3.0 + vx * t, -1.0 + vy * t), 0.25, t)
    obs = mem.obstacles(1.9)
    assert len(obs) == 1
    assert obs[0, 3] == pytest.approx(vx, abs=0.03)
    assert obs[0, 4] == pytest.approx(vy, abs=0.03)
    assert obs[0, 1] == pytest.approx(
        -1.0 + vy * 1.9, abs=0.02
    )  # the tracker does not lag
    # out of view: coasts along its velocity for velocity_hold_s, then stands still
    at = mem.obstacles(2.4)
    assert at[0, 1] == pytest.approx(-1.0 + vy * 2.4, abs=0.03)
    late = mem.obstacles(3.2)
    assert late[0, 1] == pytest.approx(
        -1.0 + vy * 2.9, abs=0.03
    )  # 1.0 s coast, then stop
    assert late[0, 3] == 0.0 and late[0, 4] == 0.0


def test_detection_jitter_on_a_static_box_is_not_motion():
    mem = ObstacleMemory()
    rng = np.random.default_rng(5)
    for k in range(30):
        x, y = 2.0 + rng.normal(0, 0.03), 0.5 + rng.normal(0, 0.03)  # 3 cm jitter
        mem.add((x, y), 0.2, 0.1 * k)
    obs = mem.obstacles(2.9)
    assert len(obs) == 1
    assert obs[0, 3] == 0.0 and obs[0, 4] == 0.0
    assert obs[0, 0] == pytest.approx(
        2.0, abs=0.07
    )  # ~4 sigma of the smoothed position


def test_bad_sightings_are_rejected():
    mem = ObstacleMemory()
    with pytest.raises(ValueError, match="finite"):
        mem.add((float("nan"), 0.0), 0.1, 0.0)
    with pytest.raises(ValueError, match="radius"):
        mem.add((0.0, 0.0), -0.1, 0.0)
    mem.add((1.0, 0.0), 0.1, 0.0)
    with pytest.raises(ValueError, match="fov_rad"):
        mem.clear_in_view((0.0, 0.0, 0.0), 0.0, 3.0, 0.1, None)
    with pytest.raises(ValueError, match="seen_points"):
        mem.clear_in_view((0.0, 0.0, 0.0), FOV, 3.0, 0.1, np.zeros((2, 4)))
