"""A brushed DC wheel motor behind an H-bridge, and the encoder geometry on its shaft.

Shared by the GPIO rig (tests/fakes/fake_rpi_gpio.py) and the simulated serial motor board
(tests/fakes/serial_board.py) so both drivers are tested against the same wheel.

Electrical: the winding's inductance is neglected (its time constant is ~1 ms, far below the
mechanical one), so the current is `(V - ke * omega) / R`. Mechanical, at the wheel (gearbox
folded in): `J domega/dt = kt * i - b * omega - friction`, where friction is dry (Coulomb)
friction plus a settable load torque; both only oppose motion and hold a wheel at rest that
the motor's torque cannot break free (a blocked wheel stays blocked, it is not driven
backwards). The defaults give a no-load speed of ~315 RPM at 12 V, a stall torque of ~2 N m
and a mechanical time constant of ~0.1 s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

BridgeMode = Literal["drive", "coast", "brake"]


@dataclass(frozen=True)
class DcMotorParams:
    supply_v: float = 12.0
    resistance_ohm: float = 2.0
    kt: float = 0.33  # N m per A at the wheel; equals ke in V s/rad (SI units)
    inertia: float = 0.0055  # kg m^2 at the wheel, robot mass share included
    viscous: float = 0.003  # N m s/rad
    coulomb: float = 0.08  # N m dry friction (gearbox)

    @property
    def no_load_rpm(self) -> float:
        drive = self.kt * self.supply_v / self.resistance_ohm - self.coulomb
        omega = drive / (self.kt * self.kt / self.resistance_ohm + self.viscous)
        return omega * 60.0 / (2.0 * math.pi)


class DcMotor:
    """State (angle, speed) of one wheel; `step` advances it by the H-bridge's output."""

    def __init__(self, params: DcMotorParams | None = None) -> None:
        self.params = params or DcMotorParams()
        self.theta = 0.0  # rad, positive forward
        self.omega = 0.0  # rad/s
        self.load_torque = 0.0  # N m, opposes motion (>= 0)
        self.current = 0.0  # A

    @property
    def rpm(self) -> float:
        return self.omega * 60.0 / (2.0 * math.pi)

    def step(self, mode: BridgeMode, duty: float, dt: float) -> None:
        """Advance `dt` s. drive: `duty` in [-1, 1] of the supply across the winding
        (PWM averaged); coast: winding open; brake: winding shorted."""
        p = self.params
        back_emf = p.kt * self.omega
        if mode == "drive":
            self.current = (max(-1.0, min(1.0, duty)) * p.supply_v - back_emf) / p.resistance_ohm
        elif mode == "brake":
            self.current = -back_emf / p.resistance_ohm
        else:
            self.current = 0.0
        torque = p.kt * self.current - p.viscous * self.omega
        friction = p.coulomb + max(0.0, self.load_torque)
        if self.omega == 0.0:
            if abs(torque) <= friction:
                return  # held at rest by friction / the load
            net = torque - math.copysign(friction, torque)
        else:
            net = torque - math.copysign(friction, self.omega)
        new_omega = self.omega + net / p.inertia * dt
        if self.omega != 0.0 and new_omega * self.omega < 0.0 and abs(torque) <= friction:
            new_omega = 0.0  # friction stops the wheel; it cannot reverse it
        self.theta += 0.5 * (self.omega + new_omega) * dt
        self.omega = new_omega


def channel_levels(pulses: float, slot_duty: float = 0.5) -> tuple[int, int]:
    """Levels (A, B) of an encoder at `pulses` (channel-A periods turned, fractional).

    A is high for the first `slot_duty` of each period, B the same a quarter period later,
    so turning forward A leads B: (A, B) = 10, 11, 01, 00, 10, ...
    """
    frac_a = pulses - math.floor(pulses)
    shifted = pulses - 0.25
    frac_b = shifted - math.floor(shifted)
    return int(frac_a < slot_duty), int(frac_b < slot_duty)


def boundaries_between(old: float, new: float, slot_duty: float = 0.5) -> list[float]:
    """Positions (in pulses) where A or B changes level moving from `old` to `new`, in travel
    order. A boundary at x separates [.., x) from [x, ..), so either way it is crossed when
    it lies in (min, max]; the levels after it are `channel_levels(x + direction * tiny)`."""
    if new == old:
        return []
    offsets = sorted({0.0, slot_duty % 1.0, 0.25, (0.25 + slot_duty) % 1.0})
    lo, hi = min(old, new), max(old, new)
    found = []
    for base in range(math.floor(lo) - 1, math.floor(hi) + 1):
        for off in offsets:
            x = base + off
            if lo < x <= hi:
                found.append(x)
    found.sort(reverse=new < old)
    return found
