"""The pose filter: odometry with an uncertainty, corrected at every tag read (an EKF).

State: the pose (x, y, theta) and, when online calibration is on, the odometry's three
systematic errors in Borenstein and Feng's UMBmark terms:

    e_s  mean wheel diameter against the configured one, minus 1 (scale)
    e_d  right wheel's effective diameter against the left's, minus 1
    e_b  effective track against the configured one, minus 1

so a wheel's travel is its encoder's travel x (1 + e_s)(1 -/+ e_d / 2) and the heading change
is the travel difference over track x (1 + e_b). Each wheel's travel also has a random error
whose variance grows with the distance it rolled (slip, floor texture).

With a gyro (optional), the heading change is the gyro's integrated rate instead, corrected
for its bias b_g and scale error k_g, two more states: dtheta = (d_angle - b_g dt) / (1 + k_g).
While the wheels stand still the robot is not turning, so what the gyro reads is its bias:
each half second of standstill is a measurement of b_g (a zero-rate update).

A tag read is a position fix of the reader's antenna: the tag lies within the read range of
it. The covariance the filter has built up since the last fix correlates position with
heading and with the calibration, so one fix corrects all of them: two fixes on a straight
run give the true direction of travel (the heading), the curvature between fixes the
diameter ratio, the heading after a turn the track, the distance between fixes the scale.

The fix is measured against the pose at the read's time (the read is a poll period or so
old) and the correction applied to the current pose, so the motion since the read is kept.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from alpha_n_daemon.imu_config import ImuConfig
from alpha_n_daemon.localization.config import LocalizationConfig
from alpha_n_daemon.localization.tag_pass import Boundary, pass_geometry
from alpha_n_daemon.messages import Pose

#: state indices
X, Y, TH, ES, ED, EB, BG, KG = range(8)
N_STATE = 8
#: encoder changes this small between two readings are jitter of a wheel standing still
STILL_COUNTS = 1
#: a standstill this long is a zero-rate measurement of the gyro's bias
ZERO_RATE_WINDOW_S = 0.5

#: the antenna moves slower than this (m/s): it reads a tag anywhere within range of it
STILL_MPS = 0.02

#: the mean and the variance of how far before a tag a moving antenna first reads it, as
#: fractions of the read range r (and r squared): a tag passed at a uniformly distributed
#: lateral offset d in [-r, r] enters the field sqrt(r^2 - d^2) ahead, whose mean is pi r / 4
#: and whose variance is (2/3 - pi^2/16) r^2
LEAD_MEAN = math.pi / 4
LEAD_VAR = 2.0 / 3.0 - math.pi ** 2 / 16


#: a pass's two mirror-image fixes: one is taken when the other is this much less likely
#: (chi-square difference 4.6: a likelihood ratio of 10)
SIDE_EVIDENCE_CHI2 = 4.6
#: a pass during which the heading swung more than this turned round on the tag: it
#: entered and left the field on the same side, and its chord orients nothing
TURNED_ROUND_RAD = math.radians(120.0)


def wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


@dataclass(frozen=True, slots=True)
class Fix:
    """What a tag read did to the estimate."""

    applied: bool
    correction_m: float  # size of the position correction (or of the refused one)
    heading_correction_rad: float
    mahalanobis2: float  # the innovation's squared Mahalanobis distance
    reason: str  # "fixed", "inconsistent: covariance inflated", or why it was refused
    #: log of the measurement's density under the estimate before the update (how well
    #: this estimate predicted it: pose hypotheses are weighed by it)
    log_likelihood: float = math.nan


#: an in-place turn smaller than this is not worth comparing wheels and gyro over
MIN_TURN_COMPARED_RAD = math.radians(20.0)


@dataclass
class _TurnComparison:
    """An in-place turn as the wheels and the gyro measured it, with the sensitivity of
    (wheels - gyro) to each state, summed over the turn's steps."""

    wheel: float = 0.0
    gyro: float = 0.0
    var: float = 0.0
    grads: dict[int, float] = field(default_factory=dict)

    def add(self, wheel: float, gyro: float, *grads: tuple[int, float], var: float) -> None:
        self.wheel += wheel
        self.gyro += gyro
        self.var += var
        for col, g in grads:
            self.grads[col] = self.grads.get(col, 0.0) + g


@dataclass(frozen=True, slots=True)
class PassOption:
    """Where a pass puts the tag in the estimate's frame, and how uncertain that is."""

    point: np.ndarray
    cov: np.ndarray


@dataclass(frozen=True, slots=True)
class GyroModel:
    """What the filter assumes of the gyro (rad/s units)."""

    noise_density: float  # rad/s per sqrt(Hz): angle random walk
    bias_walk: float  # rad/s per sqrt(s)
    bias_sigma: float  # prior, rad/s
    scale_sigma: float  # prior, fraction

    @classmethod
    def from_config(cls, imu: ImuConfig) -> GyroModel:
        return cls(math.radians(imu.noise_density_dps), math.radians(imu.bias_walk_dps),
                   math.radians(imu.bias_sigma_dps), imu.scale_sigma)


@dataclass(frozen=True, slots=True)
class _Sample:
    x: float
    y: float
    theta: float
    t: float


class PoseFilter:
    def __init__(self, start: Pose, cfg: LocalizationConfig, metres_per_count: float,
                 track_width_m: float, history_s: float = 10.0,
                 gyro: GyroModel | None = None):
        self.cfg = cfg
        self.metres_per_count = metres_per_count
        self.track_width_m = track_width_m
        self.history_s = history_s
        self.gyro = gyro
        self.x = np.zeros(N_STATE)
        self.x[:3] = start.x, start.y, start.theta
        self.t = start.t
        pos = cfg.initial_position_sigma_m ** 2
        calib = ((cfg.wheel_scale_sigma, cfg.diameter_ratio_sigma, cfg.track_sigma)
                 if cfg.calibrate_online else (0.0, 0.0, 0.0))
        gyro_prior = (0.0, 0.0) if gyro is None else (gyro.bias_sigma, gyro.scale_sigma)
        self.P = np.diag([pos, pos, math.radians(cfg.initial_heading_sigma_deg) ** 2,
                          *(s * s for s in calib), *(s * s for s in gyro_prior)])
        self.distance_m = 0.0  # total path length driven (absolute)
        self._last_counts: tuple[int, int] | None = None
        self._last_gyro: tuple[float, float] | None = None  # integrated angle, its time
        self._still: tuple[float, float] = (0.0, 0.0)  # standstill: gyro angle, seconds
        self._turn = _TurnComparison()  # an in-place turn as both the wheels and gyro saw it
        self._A = np.zeros((3, N_STATE))  # the motion Jacobian's pose rows, less I
        self._history: deque[_Sample] = deque([_Sample(start.x, start.y, start.theta, start.t)])

    # ------------------------------------------------------------------ reading

    @property
    def pose(self) -> Pose:
        P = self.P
        cov = (float(P[X, X]), float(P[X, Y]), float(P[Y, Y]),
               float(P[X, TH]), float(P[Y, TH]), float(P[TH, TH]))
        return Pose(float(self.x[X]), float(self.x[Y]), float(self.x[TH]), self.t, cov,
                    self.distance_m)

    @property
    def calibration(self) -> tuple[float, float, float]:
        """Estimated (wheel scale, diameter ratio, track) errors, as fractions."""
        return float(self.x[ES]), float(self.x[ED]), float(self.x[EB])

    def pose_at(self, t: float) -> _Sample | None:
        """The estimate at time t (the latest sample not after t); None if older than the
        history kept."""
        if not self._history or t < self._history[0].t:
            return None
        best = self._history[0]
        for sample in self._history:
            if sample.t > t:
                break
            best = sample
        return best

    def antenna_velocity(self, t: float, offset_m: float,
                         window_s: float = 0.2) -> tuple[float, float] | None:
        """The antenna's mean velocity over the `window_s` before t (None: no history)."""
        now, before = self.pose_at(t), self.pose_at(t - window_s)
        if now is None or before is None or now.t <= before.t:
            return None
        ax1 = now.x + offset_m * math.cos(now.theta)
        ay1 = now.y + offset_m * math.sin(now.theta)
        ax0 = before.x + offset_m * math.cos(before.theta)
        ay0 = before.y + offset_m * math.sin(before.theta)
        dt = now.t - before.t
        return (ax1 - ax0) / dt, (ay1 - ay0) / dt

    # ------------------------------------------------------------------ prediction

    def update(self, left_counts: int, right_counts: int, t: float,
               gyro_angle: tuple[float, float] | None = None) -> Pose:
        """Dead-reckon from the wheels' cumulative encoder counts (the motion model) and,
        with a gyro, its integrated angle (radians, with the time it was sampled at)."""
        if self._last_counts is None:  # the first reading only sets the baseline
            self._last_counts = (left_counts, right_counts)
            self._last_gyro = gyro_angle
            self.t = t
            return self.pose
        dl_c = left_counts - self._last_counts[0]
        dr_c = right_counts - self._last_counts[1]
        if abs(dl_c) <= STILL_COUNTS and abs(dr_c) <= STILL_COUNTS:
            # standing still: a count of jitter is not motion (the counts are cumulative,
            # so nothing is lost by waiting for a real change)
            dl_c = dr_c = 0
        else:
            self._last_counts = (left_counts, right_counts)
        dl_e = dl_c * self.metres_per_count
        dr_e = dr_c * self.metres_per_count
        self.t = t
        turn = None
        if self.gyro is not None and gyro_angle is not None and self._last_gyro is not None:
            turn = (gyro_angle[0] - self._last_gyro[0], gyro_angle[1] - self._last_gyro[1])
        self._last_gyro = gyro_angle  # a gap in the gyro's samples restarts its baseline
        if dl_e or dr_e:
            self._still = (0.0, 0.0)
            self._predict(dl_e, dr_e, turn)
        elif turn is not None and turn[1] > 0:
            self._end_turn()
            self._zero_rate(*turn)
        self._history.append(_Sample(float(self.x[X]), float(self.x[Y]), float(self.x[TH]), t))
        while self._history and self._history[0].t < t - self.history_s:
            self._history.popleft()
        return self.pose

    def _predict(self, dl_e: float, dr_e: float, turn: tuple[float, float] | None) -> None:
        """One motion step; `turn`: the gyro's (angle change, seconds) over it, if any."""
        x = self.x
        s, d, b = 1.0 + x[ES], x[ED], self.track_width_m * (1.0 + x[EB])
        dl = dl_e * s * (1.0 - 0.5 * d)
        dr = dr_e * s * (1.0 + 0.5 * d)
        ds = 0.5 * (dl + dr)
        dl_s, dr_s = dl_e * (1.0 - 0.5 * d), dr_e * (1.0 + 0.5 * d)
        dl_d, dr_d = -0.5 * dl_e * s, 0.5 * dr_e * s
        # d(ds), d(dtheta) by each state that shapes the step
        grads: tuple[tuple[int, float, float], ...]
        if turn is None:  # the heading from the wheels
            dth = (dr - dl) / b
            grads = ((ES, 0.5 * (dl_s + dr_s), (dr_s - dl_s) / b),
                     (ED, 0.5 * (dl_d + dr_d), (dr_d - dl_d) / b),
                     (EB, 0.0, -dth / (1.0 + x[EB])))
        else:  # the heading from the gyro
            angle, dt = turn
            k = 1.0 + x[KG]
            dth = (angle - x[BG] * dt) / k
            grads = ((ES, 0.5 * (dl_s + dr_s), 0.0), (ED, 0.5 * (dl_d + dr_d), 0.0),
                     (BG, 0.0, -dt / k), (KG, 0.0, -dth / k))
            if self.cfg.compare_turns and abs(dth) * 0.5 * b > abs(ds):
                # turning in place: the wheels measure the turn too
                wheel = (dr - dl) / b
                self._turn.add(wheel, dth, (ES, (dr_s - dl_s) / b), (ED, (dr_d - dl_d) / b),
                               (EB, -wheel / (1.0 + x[EB])), (BG, dt / k), (KG, dth / k),
                               var=self.cfg.wheel_noise_per_sqrt_m ** 2
                               * (abs(dl_e) + abs(dr_e)) / (b * b)
                               + self.gyro.noise_density ** 2 * dt if self.gyro else 0.0)
            else:
                self._end_turn()
        mid = x[TH] + 0.5 * dth
        c, sn = math.cos(mid), math.sin(mid)
        # F = I + A with A nonzero in the pose's three rows only: F P F' = P1 + P1 A' with
        # P1 = P + A P (two small products instead of two 8 x 8 ones: this runs at 50 Hz)
        A = self._A
        A.fill(0.0)
        A[X, TH] = -ds * sn
        A[Y, TH] = ds * c
        for col, g_ds, g_dth in grads:
            A[X, col] = g_ds * c - 0.5 * ds * sn * g_dth
            A[Y, col] = g_ds * sn + 0.5 * ds * c * g_dth
            A[TH, col] = g_dth
        P = self.P
        P[:3, :] += A @ P
        P[:, :3] += P @ A.T
        k2 = self.cfg.wheel_noise_per_sqrt_m ** 2
        ql, qr = k2 * abs(dl_e), k2 * abs(dr_e)
        if turn is None:
            # each wheel's random error, mapped onto the pose (columns: left, right)
            G = np.array([[0.5 * c + 0.5 * ds * sn / b, 0.5 * c - 0.5 * ds * sn / b],
                          [0.5 * sn - 0.5 * ds * c / b, 0.5 * sn + 0.5 * ds * c / b],
                          [-1.0 / b, 1.0 / b]])
            P[:3, :3] += (G * (ql, qr)) @ G.T
        else:
            assert self.gyro is not None
            q = 0.25 * (ql + qr)  # both wheels' errors move the axle along the heading
            P[X, X] += q * c * c
            P[X, Y] += q * c * sn
            P[Y, X] += q * c * sn
            P[Y, Y] += q * sn * sn
            P[TH, TH] += self.gyro.noise_density ** 2 * turn[1]
            P[BG, BG] += self.gyro.bias_walk ** 2 * turn[1]
        if self.cfg.calibrate_online:
            drift = self.cfg.calibration_drift_per_sqrt_m ** 2 * abs(ds)
            P[ES, ES] += drift
            P[ED, ED] += drift
            P[EB, EB] += drift
        x[X] += ds * c
        x[Y] += ds * sn
        x[TH] = wrap(x[TH] + dth)
        self.distance_m += abs(ds)

    def _end_turn(self) -> None:
        """An in-place turn is over: the wheels' and the gyro's measures of it must agree.
        Their difference is a measurement of the track error against the gyro's scale
        error (and bias): each alone shifts every turn's heading by a fraction of the angle,
        the largest error left once the gyro's bias is known. It does not tell which of the
        two is off, but the filter's priors and later fixes share it out."""
        turn, self._turn = self._turn, _TurnComparison()
        if abs(turn.gyro) < MIN_TURN_COMPARED_RAD:
            return
        H = np.zeros((1, N_STATE))
        for col, g in turn.grads.items():
            H[0, col] = g
        quantisation = (2.0 * self.metres_per_count / self.track_width_m) ** 2
        R = np.array([[turn.var + quantisation]])
        nu = np.array([turn.gyro - turn.wheel])
        S = H @ self.P @ H.T + R
        if float(nu[0] ** 2 / S[0, 0]) > self.cfg.gate_chi2:
            return  # a wheel slipped, or the robot was pushed: not a calibration
        K = self.P @ H.T / S[0, 0]
        IKH = np.eye(N_STATE) - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ R @ K.T
        self._apply((K @ nu).ravel())

    def _zero_rate(self, angle: float, dt: float) -> None:
        """The wheels stood still: the robot did not turn, whatever the gyro says. Each
        ZERO_RATE_WINDOW_S of it measures the gyro's bias."""
        assert self.gyro is not None
        self.P[BG, BG] += self.gyro.bias_walk ** 2 * dt
        total_angle, total_dt = self._still[0] + angle, self._still[1] + dt
        if total_dt < ZERO_RATE_WINDOW_S:
            self._still = (total_angle, total_dt)
            return
        self._still = (0.0, 0.0)
        H = np.zeros((1, N_STATE))
        H[0, BG] = 1.0
        R = np.array([[self.gyro.noise_density ** 2 / total_dt]])
        nu = np.array([total_angle / total_dt - self.x[BG]])
        S = H @ self.P @ H.T + R
        if float(nu[0] ** 2 / S[0, 0]) > self.cfg.gate_chi2:
            # the robot was turning after all: the gyro sample paired with the first still
            # wheel reading can still hold a turn's end (at 1.5 rad/s, 20 ms of it is 1.7
            # degrees), or the robot was pushed. Taken as a bias, it bent every heading after
            # it (a 0.1 deg/s bias error believed to 0.007)
            return
        K = self.P @ H.T / S[0, 0]
        IKH = np.eye(N_STATE) - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ R @ K.T
        self.x[BG] += float((K @ nu)[BG])

    # ------------------------------------------------------------------ correction

    def fix(self, tag_xy: tuple[float, float], read_t: float, reader_offset_m: float,
            read_range_m: float, poll_period_s: float, gate_m: float) -> Fix:
        """A tag at `tag_xy` was read at `read_t`: correct the estimate.

        A read whose innovation is inconsistent with the covariance (beyond the chi-square
        gate) is still a tag of this map read within centimetres: the filter was
        over-confident, so its covariance is inflated until the read fits, unless the tag
        is farther than `gate_m` from where the estimate puts the antenna (a misplaced tag,
        or a robot that is lost: relocation helps then, not a correction)."""
        then = self.pose_at(read_t)
        if then is None:
            return Fix(False, math.nan, 0.0, math.nan, "stale read: older than the pose history")
        z, R = self._expected_antenna(tag_xy, read_t, reader_offset_m, read_range_m,
                                      poll_period_s)
        o = reader_offset_m
        h = np.array([then.x + o * math.cos(then.theta), then.y + o * math.sin(then.theta)])
        H = np.zeros((2, N_STATE))
        H[0, X] = H[1, Y] = 1.0
        H[0, TH] = -o * math.sin(then.theta)
        H[1, TH] = o * math.cos(then.theta)
        return self._correct(H, z - h, R, gate_m)

    def _correct(self, H: np.ndarray, nu: np.ndarray, R: np.ndarray, gate_m: float) -> Fix:
        """The Kalman update for a position measurement with innovation `nu` (metres), gated:
        inconsistent but near (the filter was over-confident): the covariance is inflated
        until it fits; farther than `gate_m`: refused."""
        S = H @ self.P @ H.T + R
        d2 = float(nu @ np.linalg.solve(S, nu))
        log_likelihood = -0.5 * (d2 + math.log(float(np.linalg.det(2.0 * math.pi * S))))
        size = float(math.hypot(*nu))
        reason = "fixed"
        if d2 > self.cfg.gate_chi2:
            if size > gate_m:
                return Fix(False, size, 0.0, d2,
                           f"tag is {size:.2f} m from the estimate (gate {gate_m:g} m, "
                           f"{math.sqrt(d2):.1f} sigma)", log_likelihood)
            self._inflate(H, R, nu)
            S = H @ self.P @ H.T + R
            reason = "inconsistent: covariance inflated"
        K = self.P @ H.T @ np.linalg.inv(S)
        dx = K @ nu
        IKH = np.eye(N_STATE) - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ R @ K.T  # Joseph form: stays symmetric positive
        self._apply(dx)
        return Fix(True, float(math.hypot(dx[X], dx[Y])), float(dx[TH]), d2, reason,
                   log_likelihood)

    def pass_fix(self, tag_xy: tuple[float, float], entered: tuple[float, float] | None,
                 left: tuple[float, float], reader_offset_m: float, read_range_m: float,
                 gate_m: float) -> Fix:
        """A tag has left the field: `entered` and `left` are the (before, after) poll times
        bracketing the antenna's entry (None: it was in the field from the start) and its
        exit. The boundary points fix the tag in the estimate's frame (localization/
        tag_pass.py); the difference from the map's tag is the estimate's error. When the
        pass cannot tell which side of the tag the antenna went, the side is taken only if
        the estimate makes it far likelier; otherwise the chord's midpoint is the fix and
        the offset its spread (PoseHypotheses follows both sides instead)."""
        options = self.pass_options(tag_xy, entered, left, reader_offset_m, read_range_m)
        if isinstance(options, str):
            return Fix(False, math.nan, 0.0, math.nan, options)
        if len(options) == 1:
            return self.apply_pass(tag_xy, options[0], gate_m)
        scores = [self.score(tag_xy, option) for option in options[:2]]
        best = int(np.argmin(scores))
        if max(scores) - scores[best] > SIDE_EVIDENCE_CHI2:
            return self.apply_pass(tag_xy, options[best], gate_m)
        return self.apply_pass(tag_xy, options[2], gate_m)

    def pass_options(self, tag_xy: tuple[float, float], entered: tuple[float, float] | None,
                     left: tuple[float, float], reader_offset_m: float,
                     read_range_m: float) -> list[PassOption] | str:
        """Where the pass puts the tag, in the estimate's frame: one option when it fixes
        it; the two sides and then the undecided midpoint when it cannot tell the side;
        or why it gives nothing."""
        o = reader_offset_m
        out = [self._antenna_at(t, o) for t in left]
        if out[0] is None or out[1] is None:
            return "stale pass: older than the pose history"
        exit_point = Boundary.between(out[0], out[1])
        inn = None if entered is None else [self._antenna_at(t, o) for t in entered]
        geometry = None
        if entered is not None and inn is not None and inn[0] is not None and inn[1] is not None:
            if self._swing(entered[0], left[1]) > TURNED_ROUND_RAD:
                # turned round on the tag: the antenna left the field where it entered, so
                # the chord is a few millimetres of noise in a random direction, and the
                # tag's place on its bisector says nothing (the first read fixed it)
                return "turned round in the field"
            entry_point = Boundary.between(inn[0], inn[1])
            interior = [(s.x + o * math.cos(s.theta), s.y + o * math.sin(s.theta))
                        for s in self._history if entered[1] < s.t < left[0]]
            geometry = pass_geometry(entry_point, exit_point, interior, read_range_m,
                                     self.cfg.read_range_sigma_m)
        if geometry is None:  # only the exit: the tag is behind it, as a read is ahead
            velocity = self.antenna_velocity(left[0], o)
            speed = 0.0 if velocity is None else math.hypot(*velocity)
            if velocity is None or speed < STILL_MPS:
                return "left the field without moving"
            u = np.array(velocity) / speed
            n = np.array([-u[1], u[0]])
            candidate = np.array([exit_point.x, exit_point.y]) - LEAD_MEAN * read_range_m * u
            R = ((LEAD_VAR * read_range_m ** 2 + exit_point.var) * np.outer(u, u)
                 + read_range_m ** 2 / 2.0 * np.outer(n, n))
            return [PassOption(candidate, R)]
        options = [PassOption(np.array(c), geometry.cov) for c in geometry.candidates]
        if len(options) == 2:
            options.append(PassOption(np.array(geometry.midpoint), geometry.symmetric_cov))
        return options

    def _swing(self, t0: float, t1: float) -> float:
        """How far the heading swung from where it was at `t0`, at most, until `t1`."""
        start = self.pose_at(t0)
        if start is None:
            return 0.0
        return max((abs(wrap(s.theta - start.theta)) for s in self._history
                    if t0 <= s.t <= t1), default=0.0)

    def score(self, tag_xy: tuple[float, float], option: PassOption) -> float:
        """The option's squared Mahalanobis distance from the map's tag."""
        H = self._lever_H(option.point)
        S = H @ self.P @ H.T + option.cov
        nu = np.array(tag_xy, dtype=float) - option.point
        return float(nu @ np.linalg.solve(S, nu))

    def apply_pass(self, tag_xy: tuple[float, float], option: PassOption, gate_m: float) -> Fix:
        nu = np.array(tag_xy, dtype=float) - option.point
        return self._correct(self._lever_H(option.point), nu, option.cov, gate_m)

    def _antenna_at(self, t: float, offset_m: float) -> tuple[float, float] | None:
        sample = self.pose_at(t)
        if sample is None:
            return None
        return (sample.x + offset_m * math.cos(sample.theta),
                sample.y + offset_m * math.sin(sample.theta))

    def _lever_H(self, point: np.ndarray) -> np.ndarray:
        """The Jacobian of a point measured in the estimate's frame (a past antenna position
        dead-reckoned to now) by the state: it moves with the position and turns about it."""
        H = np.zeros((2, N_STATE))
        H[0, X] = H[1, Y] = 1.0
        H[0, TH] = -(point[1] - self.x[Y])
        H[1, TH] = point[0] - self.x[X]
        return H

    def _expected_antenna(self, tag_xy: tuple[float, float], read_t: float, offset: float,
                          r: float, poll_period_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Where the antenna was at the read, given the tag, and how uncertain that is."""
        tag = np.array(tag_xy, dtype=float)
        velocity = self.antenna_velocity(read_t, offset)
        speed = 0.0 if velocity is None else math.hypot(*velocity)
        if speed < STILL_MPS:  # resting or turning on it: anywhere within range
            return tag, np.eye(2) * (r * r / 4.0)
        u = np.array(velocity) / speed
        # first read at the field's edge, up to one poll period after entering it
        late = speed * poll_period_s
        lead = LEAD_MEAN * r - 0.5 * late
        var_along = LEAD_VAR * r * r + late * late / 12.0
        # across: uniform in [-r, r] would be r^2 / 3, but the offsets of successive reads
        # are not independent (a heading error carries the robot steadily to one side) and
        # the field's edge is not crisp: r^2 / 2 keeps the heading from being over-trusted
        var_across = r * r / 2.0
        n = np.array([-u[1], u[0]])
        R = var_along * np.outer(u, u) + var_across * np.outer(n, n)
        return tag - lead * u, R

    def _inflate(self, H: np.ndarray, R: np.ndarray, nu: np.ndarray) -> None:
        """Scale the covariance until the innovation sits on the gate."""
        for _ in range(30):
            S = H @ self.P @ H.T + R
            if float(nu @ np.linalg.solve(S, nu)) <= self.cfg.gate_chi2:
                return
            self.P[:3, :3] *= 2.0
            self.P[:3, 3:] *= math.sqrt(2.0)
            self.P[3:, :3] *= math.sqrt(2.0)

    def _apply(self, dx: np.ndarray) -> None:
        self.x += dx
        self.x[TH] = wrap(self.x[TH])
        # the history moves with the estimate, so a later read is measured consistently
        ddx, ddy, dth = float(dx[X]), float(dx[Y]), float(dx[TH])
        self._history = deque(_Sample(p.x + ddx, p.y + ddy, wrap(p.theta + dth), p.t)
                              for p in self._history)

    def reset_on_tag(self, tag_xy: tuple[float, float], reader_offset_m: float,
                     read_range_m: float, t: float) -> None:
        """A relocation scan read this tag: the antenna is within range of it now, whatever
        the estimate believed. Position re-seated (its old correlations dropped), heading and
        calibration kept with their uncertainty."""
        theta = float(self.x[TH])
        o = reader_offset_m
        self.x[X] = tag_xy[0] - o * math.cos(theta)
        self.x[Y] = tag_xy[1] - o * math.sin(theta)
        j = np.array([o * math.sin(theta), -o * math.cos(theta)])  # d(axle)/d(theta)
        pos = np.eye(2) * (read_range_m ** 2 / 2.0) + np.outer(j, j) * self.P[TH, TH]
        self.P[:2, :] = 0.0
        self.P[:, :2] = 0.0
        self.P[:2, :2] = pos
        self.P[:2, TH] = self.P[TH, :2] = j * self.P[TH, TH]
        self.t = max(self.t, t)
        self._history = deque([_Sample(float(self.x[X]), float(self.x[Y]), theta, self.t)])
