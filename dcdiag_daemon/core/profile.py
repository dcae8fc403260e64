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
class SignalRef:
    """A signal of a frame layout: DBC message name and signal name."""

    message: str
    signal: str

    def __str__(self) -> str:
        return f"{self.message}.{self.signal}"


@dataclass(frozen=True)
class FrameLayout:
    """Where a drive's measurements travel on the bus, by the names of a DBC file.

    ``id_offset`` is added to each DBC message's frame id: CANopen PDOs are
    defined once at their base COB-ID (0x180, 0x280) and each node adds its
    node id.  ``voltage`` is optional; ``sync`` says that a SYNC frame marks
    the step boundary.
    """

    dbc: str
    id_offset: int
    current: SignalRef
    speed: SignalRef
    position: SignalRef
    planned_speed: SignalRef
    voltage: SignalRef | None
    sync: bool
    timeout: float

    def roles(self) -> dict[str, SignalRef]:
        """Role name -> signal, for the roles this layout carries."""
        roles = {
            "current": self.current,
            "speed": self.speed,
            "position": self.position,
            "planned_speed": self.planned_speed,
        }
        if self.voltage is not None:
            roles["voltage"] = self.voltage
        return roles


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
    frames: FrameLayout | None = None
    trajectory: str = "cnc"
    source: str = ""
    """The file the profile was read from, for messages; empty when built in code."""


EULER_ACCURACY_RATIO = 0.15
"""Forward Euler (eq. 4) keeps the electrical pole error near 1 % only for T <= 0.15 L/R."""


def profile_warnings(profile: DriveProfile) -> list[str]:
    """What is valid but unwise in a profile, as sentences for the user."""
    warnings = []
    tau = profile.motor.L / profile.motor.R
    if profile.step > EULER_ACCURACY_RATIO * tau:
        warnings.append(
            f"step T = {profile.step * 1e3:g} ms exceeds {EULER_ACCURACY_RATIO} L/R = "
            f"{EULER_ACCURACY_RATIO * tau * 1e3:.3g} ms: forward Euler (eq. 4) loses accuracy"
        )
    return warnings
