"""One drive as dcdiag knows it: the data of a drive profile.

These are plain values, already validated by the loader
(``dcdiag_daemon.profiles``); the core never reads a file.
"""

from __future__ import annotations

import math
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
    """Debounce and hysteresis of a decision, counted in judged steps.

    A fault is raised when at least ``raise_count`` of the last ``window``
    judged steps fail, and cleared once the judged steps that pass, with no
    failure among them that meets the raise rule again, add up to
    ``clear_count`` failures the fault would have shown in them (each pass
    weighs the share of its condition's steps that failed while the fault
    was held: ``core.decision``; steps that are not judged, e.g. at rest,
    count for neither).
    This replaces eq. 19's min_k > gamma, which one noisy step would fail.
    The value reported with a raise is that of the step that completed the
    count (``FaultEvent.value``), not a minimum over the window.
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


SYNC_COUNTER_MAX = 240  # CiA 301 0x1019: a SYNC counter's overflow value is 2 to 240


@dataclass(frozen=True)
class FrameLayout:
    """Where a drive's measurements travel on the bus, by the names of a DBC file.

    ``id_offset`` is added to each DBC message's frame id: CANopen PDOs are
    defined once at their base COB-ID (0x180, 0x280) and each node adds its
    node id.  ``voltage`` is optional; ``sync`` says that a SYNC frame marks
    the step boundary.

    ``tolerance``: how far from its schedule a step's stamp may be (a loaded
    gateway's receive jitter, an adapter's batches) and still be the next
    step rather than a step after lost ones; None is half a step.  Where the
    SYNC carries the CiA 301 counter it tells lost steps exactly, and
    ``sync_counter`` is where that counter wraps (the SYNC producer's 0x1019,
    the counter running 1 .. sync_counter).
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
    tolerance: float | None = None
    sync_counter: int = SYNC_COUNTER_MAX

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
class Tolerances:
    """Bands of the true parameters of a serviceable drive, as factors of the profile's motor.

    ``calibrate`` draws each factor uniformly within its band, independently
    per run: R within ``R`` times the warm-up rise 1 + ``copper_tempco`` * dT,
    dT uniform in [0, ``warm_up``] K (copper: 0.393 %/K; 40 K gives +15.7 %);
    L within ``L``; kE = kM within ``k`` (one draw for both: one flux);
    J within ``J``; kfr log-uniformly within ``kfr``.  A profile's optional
    ``calibration:`` section sets them; absent keys keep these defaults.
    """

    R: tuple[float, float] = (0.925, 1.075)
    copper_tempco: float = 0.00393
    warm_up: float = 40.0
    L: tuple[float, float] = (0.95, 1.05)
    k: tuple[float, float] = (0.9, 1.1)
    J: tuple[float, float] = (0.8, 1.2)
    kfr: tuple[float, float] = (0.5, 2.0)

    BANDS = ("R", "L", "k", "J", "kfr")

    def __post_init__(self) -> None:
        for name in self.BANDS:
            low, high = getattr(self, name)
            if not (0.0 < low <= high and math.isfinite(high)):
                raise ValueError(f"tolerance band {name} must be 0 < low <= high; got {(low, high)}")
        if not (self.copper_tempco >= 0.0 and self.warm_up >= 0.0):
            raise ValueError("copper_tempco and warm_up must be >= 0")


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
    tolerances: Tolerances = field(default_factory=Tolerances)
    source: str = ""
    """The file the profile was read from, for messages; empty when built in code."""
    criterion_speed: str = "reading"
    """omega^(k) of eq. 19: ``reading`` (the speed reading) or ``estimate`` (the state estimator's, where
    it runs).  ``reading`` by default while ``calibrate`` places gamma on the readings."""

    @property
    def has_voltage(self) -> bool:
        """Whether the drive's steps carry the armature voltage U, which the state estimator needs.

        A profile without a frame layout is simulated, and the simulator reports U.
        """
        return self.frames is None or self.frames.voltage is not None

    @property
    def judges_estimate(self) -> bool:
        """Whether eq. 19 reads the state estimator's omega^(k) rather than the speed reading."""
        return self.has_voltage and self.criterion_speed == "estimate"


CRITERION_SPEEDS = ("estimate", "reading")


EULER_ACCURACY_RATIO = 0.15
"""Forward Euler (eq. 4) keeps the electrical pole error near 1 % only for T <= 0.15 L/R."""


PLAUSIBLE_MOTOR = {
    "R": (1e-3, 1e3, "ohm"),
    "L": (1e-6, 10.0, "H"),
    "kE": (1e-4, 100.0, "V*s/rad"),
    "kM": (1e-4, 100.0, "N*m/A"),
    "J": (1e-9, 1e3, "kg*m^2"),
    "kfr": (0.0, 10.0, "N*m*s/rad"),
}
"""The ranges (SI) of DC motors from a micro motor to a large industrial one: outside, a unit slipped."""
TORQUE_CONSTANT_MISMATCH = 0.1
"""In SI units kE (V*s/rad) and kM (N*m/A) are one constant (power balance); beyond 10 % apart, one is wrong."""


def profile_warnings(profile: DriveProfile) -> list[str]:
    """What is valid but unwise in a profile, as sentences for the user."""
    warnings = []
    for name, (low, high, unit) in PLAUSIBLE_MOTOR.items():
        value = getattr(profile.motor, name)
        if not low <= value <= high:
            warnings.append(f"motor.{name} = {value:g} {unit} is outside {low:g} to {high:g} {unit}, the range of "
                            "DC motors: is its unit right?")
    kE, kM = profile.motor.kE, profile.motor.kM
    if abs(kE - kM) > TORQUE_CONSTANT_MISMATCH * max(kE, kM):
        warnings.append(f"motor.kE = {kE:g} V*s/rad and motor.kM = {kM:g} N*m/A differ by more than "
                        f"{TORQUE_CONSTANT_MISMATCH:.0%}; in SI units they are one constant")
    tau = profile.motor.L / profile.motor.R
    if profile.step > EULER_ACCURACY_RATIO * tau:
        warnings.append(
            f"step T = {profile.step * 1e3:g} ms exceeds {EULER_ACCURACY_RATIO} L/R = "
            f"{EULER_ACCURACY_RATIO * tau * 1e3:.3g} ms: forward Euler (eq. 4) loses accuracy"
        )
    return warnings
