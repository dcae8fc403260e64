"""Setpoint trajectories: the speed a CNC or robot commands, and the load it meets.

A trajectory is a piecewise-linear setpoint speed omega*(t) (ramps of a
given acceleration, cruises, dwells at standstill, reversals through zero)
with a piecewise-constant load torque M(t) in the sign convention of eq. 3
(positive M opposes positive speed).  It is built from rest by chaining
segments; each builder method returns a new trajectory:

    Trajectory().ramp_to(150.0, 700.0).hold(0.5, load=0.6).ramp_to(0.0, 700.0)

After its last segment a trajectory holds its last speed with no load.

The drive controller reads omega*(t) and its acceleration for feed-forward
at every control substep; the diagnostic criterion reads the planned speed
omega*(k+1) = omega*((k+1) T) of each telemetry step k (eq. 22-23).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .profile import DriveProfile

PRESET_ACCELERATION_SHARE = 0.5
"""Presets ramp at this share of the nominal motor's current-limited acceleration
kM*I_max/J, leaving the rest of the current for friction, load and control."""

CUTTING_TORQUE_SHARE = 0.25
"""The "cnc" preset's cutting torque as a share of the stall torque kM*I_max."""

CRUISE_LOAD_SHARES = (0.1, 0.3, 0.15, 0.4, 0.05, 0.25)
"""The "cruise" preset's load levels, in this order, as shares of the stall torque kM*I_max.

The steps go up and down by different amounts, so that the current takes
several levels at one speed (R and kE then separate in eq. 2); the highest
leaves 0.6 of the stall torque for friction, control and an overload."""
CRUISE_LOAD_SECONDS = 1.5
"""How long the "cruise" preset holds each load level (s)."""

PRESETS = {
    "ramps": "ramp to nominal speed, cruise, down to half, cruise, up again, stop, dwell",
    "reversal": "ramp to +nominal, cruise, reverse through zero to -nominal, cruise, stop, dwell",
    "cnc": "machining cycle: rapid, feed with cutting load, stop, dwell, rapid return to start, dwell",
    "cruise": "spindle or conveyor: ramp to nominal speed, long cruise as the load steps between levels, stop, dwell",
}
"""Names of the preset trajectories with a one-line description each."""


@dataclass(frozen=True)
class Trajectory:
    """omega*(t) through the breakpoints (times[i], speeds[i]); loads[i] acts on segment i.

    Build one with the chaining methods rather than by hand; the breakpoint
    times must rise strictly and there is one load per segment.
    """

    times: tuple[float, ...] = (0.0,)
    speeds: tuple[float, ...] = (0.0,)
    loads: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if len(self.times) != len(self.speeds) or len(self.loads) != len(self.times) - 1:
            raise ValueError(
                f"a trajectory needs one speed per breakpoint and one load per segment; got "
                f"{len(self.times)} times, {len(self.speeds)} speeds, {len(self.loads)} loads"
            )
        if any(b <= a for a, b in zip(self.times, self.times[1:])):
            raise ValueError(f"breakpoint times must rise strictly; got {self.times}")

    @property
    def duration(self) -> float:
        """Time of the last breakpoint (s)."""
        return self.times[-1]

    @property
    def final_speed(self) -> float:
        return self.speeds[-1]

    def _append(self, duration: float, speed: float, load: float) -> "Trajectory":
        return Trajectory(
            self.times + (self.duration + duration,),
            self.speeds + (float(speed),),
            self.loads + (float(load),),
        )

    def ramp_to(self, speed: float, acceleration: float) -> "Trajectory":
        """A ramp at |acceleration| (rad/s^2) from the current speed to ``speed`` (rad/s), unloaded."""
        if not (acceleration > 0.0 and math.isfinite(acceleration)):
            raise ValueError(f"acceleration must be positive and finite; got {acceleration}")
        change = abs(speed - self.final_speed)
        if change == 0.0:
            return self
        return self._append(change / acceleration, speed, 0.0)

    def hold(self, duration: float, load: float = 0.0) -> "Trajectory":
        """Cruise at the current speed for ``duration`` s against a load of magnitude ``load`` (N*m).

        The load opposes the motion, as a cutting force resists the feed; at
        standstill there is no motion to oppose and ``load`` must be 0.
        """
        if not duration > 0.0:
            raise ValueError(f"a hold needs a positive duration; got {duration}")
        if load < 0.0:
            raise ValueError(f"load is a magnitude opposing the motion; got {load}")
        if load and self.final_speed == 0.0:
            raise ValueError("a load opposes motion: a hold at standstill cannot carry one")
        return self._append(duration, self.final_speed, math.copysign(load, self.final_speed))

    def dwell(self, duration: float) -> "Trajectory":
        """Standstill for ``duration`` s; the trajectory must be at rest."""
        if self.final_speed != 0.0:
            raise ValueError(f"a dwell needs standstill; ramp to 0 first (speed is {self.final_speed})")
        return self.hold(duration)

    def repeat(self, times: int) -> "Trajectory":
        """This trajectory ``times`` times in a row; it must start and end at the same speed."""
        if times < 1:
            raise ValueError(f"repeat needs at least 1; got {times}")
        if self.final_speed != self.speeds[0]:
            raise ValueError("only a trajectory that ends at its starting speed can repeat")
        out_t, out_w, out_m = list(self.times), list(self.speeds), list(self.loads)
        for i in range(1, times):
            offset = i * self.duration
            out_t += [t + offset for t in self.times[1:]]
            out_w += self.speeds[1:]
            out_m += self.loads
        return Trajectory(tuple(out_t), tuple(out_w), tuple(out_m))

    def displacement(self) -> float:
        """The shaft angle the trajectory travels from its start to its end (rad)."""
        t, w = np.asarray(self.times), np.asarray(self.speeds)
        return float(np.sum(np.diff(t) * (w[1:] + w[:-1]) / 2.0))

    def _segment(self, t) -> np.ndarray:
        """Index of the segment holding each time; -1 before the start, len(loads) after the end."""
        return np.searchsorted(np.asarray(self.times), np.asarray(t, dtype=float), side="right") - 1

    def speed(self, t) -> np.ndarray:
        """omega*(t) (rad/s) at the times ``t`` (s)."""
        return np.interp(np.asarray(t, dtype=float), self.times, self.speeds)

    def acceleration(self, t) -> np.ndarray:
        """d omega*/dt at ``t``: the slope of the segment that starts at or before ``t``; 0 outside."""
        slopes = np.diff(self.speeds) / np.diff(self.times)
        return _per_segment(slopes, self._segment(t))

    def load(self, t) -> np.ndarray:
        """Load torque M(t) (N*m, eq. 3 sign) at ``t``; 0 outside the trajectory."""
        return _per_segment(np.asarray(self.loads, dtype=float), self._segment(t))

    def planned_speed(self, n_steps: int, step: float, first: int = 0) -> np.ndarray:
        """omega*(k+1) = omega*((k+1) T) for the telemetry steps k = first .. first+n_steps-1."""
        return self.speed(np.arange(first + 1, first + n_steps + 1) * step)


def _per_segment(values: np.ndarray, segment: np.ndarray) -> np.ndarray:
    """values[segment], with 0 before the first segment (-1) and after the last (len)."""
    padded = np.concatenate(([0.0], values, [0.0]))
    return padded[segment + 1]


def preset_acceleration(profile: DriveProfile) -> float:
    """The presets' ramp acceleration: a share of kM*I_max/J of the nominal motor (rad/s^2)."""
    m = profile.motor
    return PRESET_ACCELERATION_SHARE * m.kM * profile.limits.current / m.J


def preset(name: str, profile: DriveProfile) -> Trajectory:
    """The preset trajectory ``name`` (see ``PRESETS``) scaled to the profile's nominal speed."""
    w = profile.nominal_speed
    a = preset_acceleration(profile)
    start = Trajectory().dwell(0.1)
    if name == "ramps":
        return (
            start.ramp_to(w, a).hold(0.5).ramp_to(w / 2, a).hold(0.5)
            .ramp_to(w, a).hold(0.5).ramp_to(0.0, a).dwell(0.5)
        )
    if name == "reversal":
        return start.ramp_to(w, a).hold(0.5).ramp_to(-w, a).hold(0.5).ramp_to(0.0, a).dwell(0.5)
    if name == "cnc":
        cutting = CUTTING_TORQUE_SHARE * profile.motor.kM * profile.limits.current
        outward = (
            start.ramp_to(w, a).hold(0.3)  # rapid approach
            .ramp_to(0.2 * w, a).hold(1.0, load=cutting)  # feed, cutting
            .ramp_to(0.0, a).dwell(0.3)
        )
        # The rapid return cruises long enough to bring the axis back to its start.
        ramps = w * w / a  # angle covered by the ramps to and from -w
        cruise = max(outward.displacement() - ramps, 0.0) / w
        back = outward.ramp_to(-w, a)
        if cruise > 0.0:
            back = back.hold(cruise)
        return back.ramp_to(0.0, a).dwell(0.3)
    if name == "cruise":
        stall = profile.motor.kM * profile.limits.current
        cruise = start.ramp_to(w, a)
        for share in CRUISE_LOAD_SHARES:
            cruise = cruise.hold(CRUISE_LOAD_SECONDS, load=share * stall)
        return cruise.ramp_to(0.0, a).dwell(0.5)
    raise ValueError(f"unknown trajectory preset {name!r}; expected one of {', '.join(PRESETS)}")
