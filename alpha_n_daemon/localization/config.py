"""The `[localization]` section: the pose filter's noise model and its online calibration.

The filter (localization/pose_filter.py) tracks the pose with a covariance and, when
`calibrate_online` is on, the odometry's three systematic errors (UMBmark's wheel-diameter
ratio, mean wheel scale and effective track). The priors say how far from the configured
geometry the real robot may be before any tag has been read.
"""

from __future__ import annotations

from pydantic import Field

from alpha_n_daemon.config_base import StrictModel


class LocalizationConfig(StrictModel):
    #: random error of one wheel's travel, metres per square root of metre travelled (slip,
    #: floor texture); deliberately above what the simulator's default slip produces
    wheel_noise_per_sqrt_m: float = Field(default=0.002, gt=0, le=0.2)
    #: std-dev of the heading the robot starts with (it is set on its source tag by hand)
    initial_heading_sigma_deg: float = Field(default=0.5, ge=0, le=45)
    #: std-dev of the start position about the source node
    initial_position_sigma_m: float = Field(default=0.03, ge=0, le=2)
    #: estimate the wheel-diameter ratio, wheel scale and effective track from the tag fixes
    calibrate_online: bool = True
    #: prior std-dev of the right/left wheel diameter ratio's error (fraction)
    diameter_ratio_sigma: float = Field(default=0.005, ge=0, le=0.1)
    #: prior std-dev of the mean wheel diameter's error (fraction)
    wheel_scale_sigma: float = Field(default=0.01, ge=0, le=0.2)
    #: prior std-dev of the effective track's error (fraction)
    track_sigma: float = Field(default=0.03, ge=0, le=0.3)
    #: how fast the calibration may change (tyre load, wear), per square root of metre
    calibration_drift_per_sqrt_m: float = Field(default=1e-4, ge=0, le=0.01)
    #: a tag's whole pass (where the antenna entered and left its field) is a second fix,
    #: and a pass that cannot tell the side of the tag is followed as two pose hypotheses
    #: (localization/tag_pass.py, hypotheses.py); false: only the first read fixes
    tag_passes: bool = True
    #: compare the wheels' and the gyro's measure of every in-place turn (a measurement of
    #: the track error against the gyro's scale error); false: the gyro alone
    compare_turns: bool = True
    #: a straight pass that leaves the pose ambiguous between the two sides of the tag is
    #: settled on the spot: the robot backs over the tag along a slanted line
    #: (driving/side_probe.py); false: drive on and let the next tags tell
    side_probe: bool = True
    #: how well the read range is known (tag to tag, orientation): the field's edge is
    #: this soft when a tag's pass is turned into a fix (localization/tag_pass.py)
    read_range_sigma_m: float = Field(default=0.004, ge=0, le=0.1)
    #: stand still this long before each mission: the gyro's bias is measured meanwhile
    settle_s: float = Field(default=1.0, ge=0, le=60)
    #: how often a tag passed within read range is read (bent tags, speed): a tag that a
    #: pose hypothesis says was passed, unread, makes that hypothesis less likely by this
    tag_read_probability: float = Field(default=0.95, gt=0, lt=1)
    #: stand still this long before each turn in place (the robot has stopped anyway): a
    #: zero-rate measurement of the gyro's bias, whose random walk is what bends the
    #: heading on long straight runs
    turn_dwell_s: float = Field(default=0.8, ge=0, le=10)
    #: a read whose innovation is beyond this chi-square (2 degrees of freedom) is
    #: inconsistent with the filter: 13.8 is the 99.9% point
    gate_chi2: float = Field(default=13.8, gt=0, le=1000)
    #: an expected tag counts as missed once the robot is this many along-track standard
    #: deviations past where it should have been read
    miss_sigmas: float = Field(default=3.0, gt=0, le=10)
    #: the relocation search covers the region where the tag can be out to this many
    #: standard deviations of the position uncertainty
    search_sigmas: float = Field(default=3.0, gt=0, le=10)
