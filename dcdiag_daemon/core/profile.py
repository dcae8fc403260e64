"""What the estimator knows about one drive: the data of a drive profile.

These are plain values, already validated by the loader
(``dcdiag_daemon.profiles``); the core never reads a file.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class MotorParameters:
    """Physical parameters of a DC motor, SI units (eq. 2-3).

    R armature resistance (ohm), L armature inductance (H), kE back-EMF
    constant (V*s/rad), kM torque constant (N*m/A), J inertia reduced to the
    shaft (kg*m^2), kfr viscous friction (N*m*s/rad).
    """

    R: float
    L: float
    kE: float
    kM: float
    J: float
    kfr: float


@dataclass(frozen=True)
class ChannelAccuracy:
    """Relative accuracy h_i of each measuring channel (eq. 8), e.g. 0.01 for 1 %."""

    current: float
    speed: float
    position: float

    def as_tuple(self) -> tuple[float, float, float]:
        """The h_i in state order (I, omega, phi)."""
        return (self.current, self.speed, self.position)


@dataclass(frozen=True)
class Limits:
    """Technical limits of the drive: |I| (A), |U| (V), |omega| (rad/s)."""

    current: float
    voltage: float
    speed: float


@dataclass(frozen=True)
class DecisionSettings:
    """Debounce and hysteresis of a decision, counted in evaluated steps.

    A fault is raised when at least ``raise_count`` of the last ``window``
    evaluated steps fail, and cleared after ``clear_count`` consecutive
    evaluated steps pass.  The eq. 19 value reported with a decision is the
    paper's minimum over the window.
    """

    window: int = 20
    raise_count: int = 10
    clear_count: int = 200


@dataclass(frozen=True)
class DriveProfile:
    """One drive as the diagnostic daemon knows it."""

    name: str
    node_id: int
    motor: MotorParameters
    nominal_speed: float
    nominal_voltage: float
    step: float
    accuracy: ChannelAccuracy
    gamma: float
    omega_min: float
    limits: Limits
    decision: DecisionSettings = field(default_factory=DecisionSettings)
    source: str = ""
