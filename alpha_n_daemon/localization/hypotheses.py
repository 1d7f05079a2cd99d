"""Pose hypotheses: the pose filter run once per side of a tag the robot may have passed.

A straight pass over a tag measures how far beside it the antenna went, not on which side
(localization/tag_pass.py): both mirror images explain the chord. Averaging them (the
chord's midpoint, the offset as spread) is safe but learns nothing across the corridor, and
driving straight on keeps the two sides indistinguishable for ever: the heading's slow
drift, which is what walks the robot off its tags, is never seen. So each side becomes a
hypothesis, a pose filter of its own with a weight (a Gaussian sum). The robot steers by the
likeliest; steering breaks the mirror symmetry, so the next pass (its read, its chord) or
the next tag that should have been read and was not tells the sides apart, and the wrong
one fades.

Weights are updated by how well each hypothesis predicted every fix (its innovation's
density) and, for a tag its antenna passed close by without a read, by the probability of
that miss (negative information). Hypotheses that fade below `PRUNE_RATIO` of the best are
dropped, ones that have converged are merged, and at most `MAX_HYPOTHESES` are kept. A pose
reset (a relocation scan found a tag) starts again from the likeliest.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from alpha_n_daemon.localization.pose_filter import Fix, PassOption, PoseFilter
from alpha_n_daemon.messages import Pose

MAX_HYPOTHESES = 4
#: a hypothesis this much less likely than the best is dropped
PRUNE_RATIO = 1e-3
#: two hypotheses closer than this (position, heading) are one
MERGE_M = 0.004
MERGE_RAD = math.radians(0.05)
#: a side offset below this is not worth a second hypothesis: near the tag's line the chord
#: is nearly flat in the offset, so the offset is poorly measured (and biased upward)
SPLIT_MIN_OFFSET_M = 0.02
#: a hypothesis whose estimate makes one side of a pass this many times likelier than the
#: other takes that side (no split, no midpoint)
SIDE_DECIDED_RATIO = 20.0
#: a hypothesis at least this likely against the best is published as the pose's rival
RIVAL_MIN_WEIGHT = 0.02
#: a tag is being passed while the antenna is within read range + this many sigmas of it
WATCH_SIGMAS = 3.0
#: a read weighs each hypothesis by how likely it made the antenna's line to cross the
#: field; this much at least (its covariance may be too small)
MIN_REACH_PROBABILITY = 0.01
#: after a pass has ended, the antenna must come back this much closer to the tag than it
#: was then for its next approach to count (a side probe backing over the tag)
COME_BACK_M = 0.01


def _normal_cdf(z: float) -> float:
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


@dataclass
class _Approach:
    """A tag this hypothesis's antenna is passing: the closest it came, and its sigma."""

    closest_m: float
    sigma_m: float
    started_t: float  # a read of the tag since then: the fix weighed the hypothesis
    #: begun where a pass of the tag ended: it counts only if the antenna comes back
    #: closer than this (COME_BACK_M), not as it drives on out of the field
    from_m: float = math.inf


@dataclass
class Hypothesis:
    filter: PoseFilter
    log_weight: float = 0.0
    approaching: dict[str, _Approach] = field(default_factory=dict)

    def clone(self) -> Hypothesis:
        return Hypothesis(copy.deepcopy(self.filter), self.log_weight,
                          copy.deepcopy(self.approaching))


class PoseHypotheses:
    """The pose filter's interface, over one or more weighted hypotheses."""

    def __init__(self, first: PoseFilter, tags: dict[str, tuple[float, float]],
                 reader_offset_m: float, read_range_m: float, read_probability: float):
        self.hypotheses = [Hypothesis(first)]
        self.tag_ids = list(tags)
        self.tag_xy = np.array([tags[t] for t in self.tag_ids], dtype=float).reshape(-1, 2)
        self._index = {tag: i for i, tag in enumerate(self.tag_ids)}
        self.offset = reader_offset_m
        self.range = read_range_m
        self.read_probability = read_probability
        self._read_at: dict[str, float] = {}  # tag id -> time of its latest read
        self.splits = 0  # for the log and the tests

    # ------------------------------------------------------------------ reading

    @property
    def best(self) -> PoseFilter:
        return max(self.hypotheses, key=lambda h: h.log_weight).filter

    @property
    def pose(self) -> Pose:
        """The likeliest hypothesis's pose, with the runner-up as its rival if it is still
        in the running (weight ratio >= RIVAL_MIN_WEIGHT)."""
        if len(self.hypotheses) == 1:
            return self.best.pose
        ranked = sorted(self.hypotheses, key=lambda h: h.log_weight, reverse=True)
        pose = ranked[0].filter.pose
        if ranked[1].log_weight - ranked[0].log_weight < math.log(RIVAL_MIN_WEIGHT):
            return pose
        x = ranked[1].filter.x
        return dataclasses.replace(pose, rival=(float(x[0]), float(x[1]), float(x[2])))

    @property
    def distance_m(self) -> float:
        return self.best.distance_m

    @property
    def weights(self) -> list[float]:
        top = max(h.log_weight for h in self.hypotheses)
        raw = [math.exp(h.log_weight - top) for h in self.hypotheses]
        total = sum(raw)
        return [w / total for w in raw]

    # ------------------------------------------------------------------ prediction

    def update(self, left_counts: int, right_counts: int, t: float,
               gyro_angle: tuple[float, float] | None = None) -> Pose:
        for h in self.hypotheses:
            h.filter.update(left_counts, right_counts, t, gyro_angle)
        if len(self.hypotheses) > 1:
            for h in self.hypotheses:
                self._watch_tags(h, t)
            self._prune()
        return self.pose

    def _antenna_view(self, h: Hypothesis) -> tuple[np.ndarray, float, float]:
        """Every tag's distance from this hypothesis's antenna; its position's sigma, in
        the largest direction and across the way (what a miss says)."""
        ax, ay, _, sigma_across = self._antenna_frame(h)
        sigma = math.sqrt(max(float(np.linalg.eigvalsh(h.filter.P[:2, :2])[-1]), 1e-12))
        dist = np.hypot(self.tag_xy[:, 0] - ax, self.tag_xy[:, 1] - ay)
        return dist, sigma, sigma_across

    def _antenna_frame(self, h: Hypothesis) -> tuple[float, float, np.ndarray, float]:
        """This hypothesis's antenna (x, y), the unit vector across its way, and its
        position's sigma across the way."""
        f = h.filter
        theta = float(f.x[2])
        ax = float(f.x[0]) + self.offset * math.cos(theta)
        ay = float(f.x[1]) + self.offset * math.sin(theta)
        n = np.array([-math.sin(theta), math.cos(theta)])
        sigma_across = math.sqrt(max(float(n @ f.P[:2, :2] @ n), 1e-12))
        return ax, ay, n, sigma_across

    def _watch_tags(self, h: Hypothesis, t: float) -> None:
        """Negative information: a tag this hypothesis's antenna has just passed within
        reach of, unread, makes it less likely by the probability of that miss."""
        if not len(self.tag_ids):
            return
        dist, sigma, sigma_across = self._antenna_view(h)
        reach = self.range + WATCH_SIGMAS * sigma
        for i in np.flatnonzero(dist < reach):
            tag = self.tag_ids[int(i)]
            seen = h.approaching.get(tag)
            if seen is None:
                h.approaching[tag] = _Approach(float(dist[i]), sigma_across, t)
            elif dist[i] < seen.closest_m:
                seen.closest_m, seen.sigma_m = float(dist[i]), sigma_across
        still_near = {self.tag_ids[int(i)] for i in np.flatnonzero(dist < reach + 0.02)}
        for tag in [k for k in h.approaching if k not in still_near]:
            approach = h.approaching.pop(tag)
            if self._read_at.get(tag, -math.inf) >= approach.started_t:
                continue  # it was read: the fix weighed this hypothesis already
            if approach.closest_m > approach.from_m - COME_BACK_M:
                continue  # drove on out of the field its pass had just left
            s = max(approach.sigma_m, 1e-3)
            m = approach.closest_m
            p_inside = _normal_cdf((self.range - m) / s) - _normal_cdf((-self.range - m) / s)
            h.log_weight += math.log(max(1.0 - self.read_probability * p_inside, 1e-6))

    def _reach_probability(self, h: Hypothesis, tag_xy: tuple[float, float]) -> float:
        """How likely this hypothesis made it that the antenna's line of travel (along its
        heading, either way) crosses the tag's field: the read's own fix weighs where, this
        weighs whether. A side probe's back line that passes 7.5 cm beside the tag by the
        rival makes a read nearly impossible by it, which the fix alone (a read anywhere on
        the field's edge) says only weakly."""
        ax, ay, n, sigma_across = self._antenna_frame(h)
        beside = abs(float(n @ np.array([tag_xy[0] - ax, tag_xy[1] - ay])))
        s = max(sigma_across, 1e-3)
        return _normal_cdf((self.range - beside) / s) - _normal_cdf((-self.range - beside) / s)

    def _after_pass(self, tag_id: str, t: float) -> None:
        """The pass has ended: each hypothesis's next approach of the tag starts here, so
        a side probe that backs over it unread weighs against the hypothesis that expected
        the read."""
        if tag_id not in self._index:
            return
        i = self._index[tag_id]
        for h in self.hypotheses:
            dist, _, sigma_across = self._antenna_view(h)
            h.approaching[tag_id] = _Approach(math.inf, sigma_across, t, float(dist[i]))

    # ------------------------------------------------------------------ correction

    def fix(self, tag_id: str, tag_xy: tuple[float, float], read_t: float,
            reader_offset_m: float, read_range_m: float, poll_period_s: float,
            gate_m: float) -> Fix:
        self._read_at[tag_id] = read_t
        if len(self.hypotheses) > 1:
            for h in self.hypotheses:
                h.log_weight += math.log(max(self._reach_probability(h, tag_xy),
                                             MIN_REACH_PROBABILITY))
        results = []
        for h in self.hypotheses:
            fix = h.filter.fix(tag_xy, read_t, reader_offset_m, read_range_m, poll_period_s,
                               gate_m)
            if not math.isnan(fix.log_likelihood):
                h.log_weight += fix.log_likelihood
            results.append((h, fix))
        best = max(self.hypotheses, key=lambda h: h.log_weight)
        self._prune()
        return next(fix for h, fix in results if h is best)

    def pass_fix(self, tag_id: str, tag_xy: tuple[float, float],
                 entered: tuple[float, float] | None, left: tuple[float, float],
                 reader_offset_m: float, read_range_m: float, gate_m: float) -> Fix:
        """A tag's pass: each hypothesis takes it; one that cannot tell the side becomes
        two, one per side, weighed by how well each side fits."""
        self._read_at[tag_id] = left[0]
        grown: list[Hypothesis] = []
        results: list[tuple[Hypothesis, Fix]] = []
        for h in self.hypotheses:
            options = h.filter.pass_options(tag_xy, entered, left, reader_offset_m,
                                            read_range_m)
            if isinstance(options, str):
                grown.append(h)
                results.append((h, Fix(False, math.nan, 0.0, math.nan, options)))
                continue
            if len(options) == 1:
                sides = [(h, options[0])]
            elif (decided := self._decided_side(h.filter, tag_xy, options[0],
                                                options[1])) is not None:
                sides = [(h, decided)]  # the hypothesis already knows the side
            elif (math.dist(options[0].point.tolist(), options[1].point.tolist())
                  < 2 * SPLIT_MIN_OFFSET_M):
                sides = [(h, options[2])]  # near the tag's line: the sides barely differ
            else:
                self.splits += 1
                sides = [(h, options[0]), (h.clone(), options[1])]
            for hyp, option in sides:
                fix = hyp.filter.apply_pass(tag_xy, option, gate_m)
                if not math.isnan(fix.log_likelihood):
                    hyp.log_weight += fix.log_likelihood
                grown.append(hyp)
                results.append((hyp, fix))
        self.hypotheses = grown
        best = max(self.hypotheses, key=lambda h: h.log_weight)
        self._prune()
        self._after_pass(tag_id, left[1])
        return next(fix for h, fix in results if h is best)

    @staticmethod
    def _decided_side(f: PoseFilter, tag_xy: tuple[float, float], a: PassOption,
                      b: PassOption) -> PassOption | None:
        """The side this hypothesis's own estimate already picks (one side this many
        times likelier than the other: SIDE_DECIDED_RATIO), else None. Taking the midpoint
        instead would throw away what the estimate knows across the corridor, as after a
        side probe, where the pass is close to the tag's line."""
        score_a, score_b = f.score(tag_xy, a), f.score(tag_xy, b)
        if abs(score_a - score_b) < 2.0 * math.log(SIDE_DECIDED_RATIO):
            return None
        return a if score_a < score_b else b

    def reset_on_tag(self, tag_xy: tuple[float, float], reader_offset_m: float,
                     read_range_m: float, t: float) -> None:
        keep = max(self.hypotheses, key=lambda h: h.log_weight)
        keep.filter.reset_on_tag(tag_xy, reader_offset_m, read_range_m, t)
        self.hypotheses = [Hypothesis(keep.filter)]

    # ------------------------------------------------------------------ bookkeeping

    def _prune(self) -> None:
        ranked = sorted(self.hypotheses, key=lambda h: h.log_weight, reverse=True)
        top = ranked[0].log_weight
        kept: list[Hypothesis] = []
        for h in ranked:
            if h.log_weight < top + math.log(PRUNE_RATIO):
                break
            twin = next((k for k in kept if self._same(k.filter, h.filter)), None)
            if twin is not None:  # converged: one hypothesis, the weights added
                twin.log_weight = float(np.logaddexp(twin.log_weight, h.log_weight))
                continue
            kept.append(h)
            if len(kept) == MAX_HYPOTHESES:
                break
        # renormalise so the best has weight 1 (log 0): no drift to -inf over a long run
        shift = max(h.log_weight for h in kept)
        for h in kept:
            h.log_weight -= shift
        self.hypotheses = kept

    @staticmethod
    def _same(a: PoseFilter, b: PoseFilter) -> bool:
        dtheta = abs(math.atan2(math.sin(a.x[2] - b.x[2]), math.cos(a.x[2] - b.x[2])))
        return bool(math.hypot(a.x[0] - b.x[0], a.x[1] - b.x[1]) < MERGE_M
                    and dtheta < MERGE_RAD)
