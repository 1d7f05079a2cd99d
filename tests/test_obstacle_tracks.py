"""Velocity tracks of remembered obstacles: least-squares fit, uncertainty, prediction,
corridor frame, setting walked-past people aside."""

from __future__ import annotations

import math

import numpy as np
import pytest

from alpha_n_daemon.driving.follower import Segment
from alpha_n_daemon.driving.obstacle_tracks import (
    MAX_COAST_S,
    MIN_SAMPLES,
    MIN_SPAN_S,
    TRACK_WINDOW_S,
    ObstacleTracker,
    in_corridor,
)
from alpha_n_daemon.navigation.config import ObstacleMemoryConfig
from alpha_n_daemon.navigation.obstacle_memory import ObstacleMemory

PERIOD = 0.1  # camera frames


def walk(mem: ObstacleMemory, tracker: ObstacleTracker, start: tuple[float, float],
         velocity: tuple[float, float], t0: float, t1: float, radius: float = 0.2,
         noise: float = 0.0, rng: np.random.Generator | None = None) -> float:
    """Sight a disc moving at `velocity` every frame from t0 to t1 (as the avoider does:
    memory first, then the tracker); returns the last frame's time."""
    t = t0
    while t <= t1 + 1e-9:
        dx = dy = 0.0
        if noise:
            assert rng is not None
            dx, dy = noise * rng.standard_normal(2)
        mem.add((start[0] + velocity[0] * (t - t0) + dx, start[1] + velocity[1] * (t - t0) + dy),
                radius, t)
        tracker.update(mem.items)
        last, t = t, t + PERIOD
    return last


def test_a_walker_gets_its_velocity_and_a_small_uncertainty():
    mem, tracker = ObstacleMemory(), ObstacleTracker()
    t = walk(mem, tracker, (4.0, 0.0), (-0.3, 0.05), 0.0, 1.5)
    (tr,) = tracker.tracks()
    assert tr.fitted and tr.samples == 16
    assert (tr.vx, tr.vy) == pytest.approx((-0.3, 0.05), abs=1e-9)
    assert tr.sigma_v == pytest.approx(0.0, abs=1e-9)
    assert (tr.x, tr.y) == pytest.approx((4.0 - 0.3 * t, 0.05 * t), abs=1e-9)
    assert tr.t_ref == pytest.approx(t)
    # constant-velocity prediction, out of view for a while
    assert tr.position_at(t + 3.0) == pytest.approx((4.0 - 0.3 * (t + 3.0), 0.05 * (t + 3.0)))


def test_no_velocity_until_enough_sightings_span_enough_time():
    mem, tracker = ObstacleMemory(), ObstacleTracker()
    walk(mem, tracker, (3.0, 0.0), (-0.3, 0.0), 0.0, PERIOD * (MIN_SAMPLES - 2))
    (tr,) = tracker.tracks()
    assert not tr.fitted and math.isinf(tr.sigma_v) and (tr.vx, tr.vy) == (0.0, 0.0)
    walk(mem, tracker, (3.0 - 0.3 * PERIOD * (MIN_SAMPLES - 1), 0.0), (-0.3, 0.0),
         PERIOD * (MIN_SAMPLES - 1), MIN_SPAN_S + 0.05)
    (tr,) = tracker.tracks()
    assert tr.fitted and tr.vx == pytest.approx(-0.3)


def test_a_noisy_standing_box_is_known_to_stand():
    # 8 cm of range noise (2 % at 4 m): a 1 s slope wanders by about 0.1 m/s; the 2 s fit
    # and its standard error say "standing" with confidence
    rng = np.random.default_rng(5)
    mem, tracker = ObstacleMemory(), ObstacleTracker()
    walk(mem, tracker, (4.0, 0.0), (0.0, 0.0), 0.0, 3.0, noise=0.08, rng=rng)
    (tr,) = tracker.tracks()
    assert tr.fitted and 0.01 < tr.sigma_v < 0.06
    assert tr.speed < 2.5 * tr.sigma_v + 0.02


def test_only_the_last_window_is_fitted_and_a_long_gap_starts_afresh():
    mem, tracker = ObstacleMemory(), ObstacleTracker()
    walk(mem, tracker, (0.0, 0.0), (0.3, 0.0), 0.0, 4.0)
    (tr,) = tracker.tracks()
    assert tr.span_s == pytest.approx(TRACK_WINDOW_S, abs=PERIOD)
    # unseen for 2.5 s (longer than STALE_GAP_S), then seen standing where it went
    mem_cfg = ObstacleMemoryConfig(merge_distance_m=2.0)  # still the same obstacle
    mem2, tracker2 = ObstacleMemory(mem_cfg), ObstacleTracker()
    walk(mem2, tracker2, (0.0, 0.0), (0.3, 0.0), 0.0, 2.0)
    walk(mem2, tracker2, (1.4, 0.0), (0.0, 0.0), 4.5, 4.8)
    (tr,) = tracker2.tracks()
    assert len(mem2) == 1 and tr.samples == 4 and not tr.fitted


def test_tracks_follow_the_memory_and_a_passed_person_is_set_aside_until_seen_again():
    mem, tracker = ObstacleMemory(), ObstacleTracker()
    walk(mem, tracker, (3.0, 0.0), (-0.3, 0.0), 0.0, 1.0)
    walk(mem, tracker, (0.0, 2.0), (0.0, 0.0), 0.0, 1.0, radius=0.1)
    assert len(tracker.tracks()) == 2
    person = next(tr for tr in tracker.tracks() if tr.vx < -0.1)
    box = next(tr for tr in tracker.tracks() if tr.key != person.key)
    tracker.ignore(person.key)
    assert tracker.is_ignored(person.key)
    assert [tr.key for tr in tracker.tracks()] == [box.key]
    assert len(tracker.tracks(include_ignored=True)) == 2
    (item,) = tracker.ignored_items()
    assert item.vx < -0.1
    # seen again: it counts again
    walk(mem, tracker, (3.0 - 0.3 * 1.1, 0.0), (-0.3, 0.0), 1.1, 1.1)
    assert not tracker.is_ignored(person.key) and tracker.ignored_items() == []
    # forgotten by the memory: forgotten here
    mem.obstacles(100.0)
    tracker.update(mem.items)
    assert tracker.tracks() == [] and len(tracker) == 0


def test_prediction_stops_after_the_longest_coast():
    mem, tracker = ObstacleMemory(), ObstacleTracker()
    t = walk(mem, tracker, (0.0, 0.0), (0.5, 0.0), 0.0, 1.0)
    (tr,) = tracker.tracks()
    far = tr.position_at(t + MAX_COAST_S)
    assert tr.position_at(t + MAX_COAST_S + 5.0) == pytest.approx(far)
    assert tr.position_at(t - 1.0) == pytest.approx((tr.x, tr.y))  # never backwards


def test_a_track_in_the_frame_of_a_corridor():
    mem, tracker = ObstacleMemory(), ObstacleTracker()
    t = walk(mem, tracker, (1.1, 3.0), (0.0, -0.3), 0.0, 1.0)  # walking south
    (tr,) = tracker.tracks()
    north = Segment(1.0, 0.0, 1.0, 5.0)  # a corridor running north from (1, 0)
    ct = in_corridor(tr, north, t + 1.0)
    assert ct.along == pytest.approx(3.0 - 0.3 * (t + 1.0))
    assert ct.lateral == pytest.approx(-0.1)  # east of a northbound line: its right
    assert (ct.v_along, ct.v_lateral) == pytest.approx((-0.3, 0.0), abs=1e-9)
    assert ct.fitted and ct.radius == pytest.approx(0.2) and ct.key == tr.key


def test_window_must_be_positive():
    with pytest.raises(ValueError):
        ObstacleTracker(window_s=0.0)
