"""Loading drive profiles (``drives/*.yaml``): validate once, at the edge.

Every error names the file, the key and what was expected; unknown keys are
errors, so a misspelt key can never silently fall back to a default.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import yaml

from .core.measuring import measuring_system_identifiable
from .core.trajectory import PRESETS
from .core.profile import (
    ChannelAccuracy,
    DecisionSettings,
    DriveProfile,
    FrameLayout,
    Limits,
    MotorParameters,
    SignalRef,
    Tolerances,
)
from .errors import ProfileError
from .units import UnitError, parse_quantity

PROFILE_SUFFIXES = (".yaml", ".yml")


class _Section:
    """One mapping of the YAML document, which hands out its keys one by one."""

    def __init__(self, source: str, prefix: str, data: Any):
        self.source, self.prefix = source, prefix
        if not isinstance(data, dict):
            raise ProfileError(source, prefix or "(top level)", f"expected a mapping, got {data!r}")
        self.data = data
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str, message: str) -> ProfileError:
        return ProfileError(self.source, self.key(name), message)

    def raw(self, name: str, default: Any = ...) -> Any:
        self.used.add(name)
        if name not in self.data:
            if default is ...:
                raise self.error(name, "is required")
            return default
        return self.data[name]

    def section(self, name: str, required: bool = True) -> "_Section | None":
        value = self.raw(name, ... if required else None)
        return None if value is None else _Section(self.source, self.key(name), value)

    def quantity(self, name: str, quantity: str, *, minimum: float = 0.0, strict: bool = True,
                 maximum: float = math.inf, default: Any = ...) -> float:
        value = self.raw(name, default)
        try:
            number = parse_quantity(value, quantity)
        except UnitError as err:
            raise self.error(name, str(err)) from None
        low_ok = number > minimum if strict else number >= minimum
        if not (math.isfinite(number) and low_ok and number <= maximum):
            bound = f"{'>' if strict else '>='} {minimum:g}"
            upper = f" and <= {maximum:g}" if math.isfinite(maximum) else ""
            raise self.error(name, f"expected a {quantity} {bound}{upper} (SI units), got {value!r}")
        return number

    def integer(self, name: str, minimum: int, maximum: int, default: Any = ...) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int) or not minimum <= value <= maximum:
            raise self.error(name, f"expected a whole number from {minimum} to {maximum}, got {value!r}")
        return value

    def text(self, name: str, default: Any = ...) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str) or not value.strip():
            raise self.error(name, f"expected a non-empty string, got {value!r}")
        return value

    def finish(self) -> None:
        unknown = sorted(set(map(str, self.data)) - self.used)
        if unknown:
            known = ", ".join(sorted(self.used))
            raise self.error(unknown[0], f"unknown key; expected one of: {known}")


def _motor(s: _Section) -> MotorParameters:
    motor = MotorParameters(
        R=s.quantity("R", "resistance"),
        L=s.quantity("L", "inductance"),
        kE=s.quantity("kE", "torque constant"),
        kM=s.quantity("kM", "torque constant"),
        J=s.quantity("J", "inertia"),
        kfr=s.quantity("kfr", "friction", strict=False),
    )
    s.finish()
    return motor


def _tolerances(s: _Section) -> Tolerances:
    """Bands are [low, high] factors; ``copper_tempco`` (1/K) and ``warm_up`` (K) numbers."""
    defaults = Tolerances()
    values: dict[str, Any] = {}
    for name in Tolerances.BANDS:
        value = s.raw(name, getattr(defaults, name))
        if (not isinstance(value, (list, tuple)) or len(value) != 2
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)):
            raise s.error(name, f"expected [low, high] factors, got {value!r}")
        values[name] = (float(value[0]), float(value[1]))
    for name in ("copper_tempco", "warm_up"):
        value = s.raw(name, getattr(defaults, name))
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise s.error(name, f"expected a number, got {value!r}")
        values[name] = float(value)
    s.finish()
    try:
        return Tolerances(**values)
    except ValueError as err:
        raise ProfileError(s.source, s.prefix, str(err)) from None


def _signal(s: _Section, name: str, required: bool = True) -> SignalRef | None:
    value = s.raw(name, ... if required else None)
    if value is None:
        return None
    if not isinstance(value, str) or value.count(".") != 1 or "" in value.split("."):
        raise s.error(name, f"expected MESSAGE.SIGNAL naming a signal of the DBC file, got {value!r}")
    message, signal = value.split(".")
    return SignalRef(message.strip(), signal.strip())


def _frames(s: _Section, node_id: int, profile_path: Path) -> FrameLayout:
    dbc = s.text("dbc")
    dbc_path = (profile_path.parent / dbc).resolve()
    if not dbc_path.is_file():
        raise s.error("dbc", f"expected a DBC file (relative to the profile), {dbc_path} does not exist")
    offset = s.raw("id_offset", "node_id")
    if offset == "node_id":
        offset = node_id
    elif isinstance(offset, bool) or not isinstance(offset, int) or not 0 <= offset < 2**29:
        raise s.error("id_offset", f"expected node_id or a whole number from 0 to 2^29-1, got {offset!r}")
    sync = s.raw("sync", False)
    if not isinstance(sync, bool):
        raise s.error("sync", f"expected true or false, got {sync!r}")
    layout = FrameLayout(
        dbc=str(dbc_path),
        id_offset=offset,
        current=_signal(s, "current"),
        speed=_signal(s, "speed"),
        position=_signal(s, "position"),
        planned_speed=_signal(s, "planned_speed"),
        voltage=_signal(s, "voltage", required=False),
        sync=sync,
        timeout=s.quantity("timeout", "time", default=0.05),
    )
    s.finish()
    return layout


def parse_profile(data: Any, source: str, path: Path | None = None) -> DriveProfile:
    """A profile from a parsed YAML document; ``source`` names it in errors."""
    top = _Section(source, "", data)
    name = top.text("name")
    node_id = top.integer("node_id", 1, 127)
    motor = _motor(top.section("motor"))
    nominal = top.section("nominal")
    nominal_speed = nominal.quantity("speed", "speed")
    nominal_voltage = nominal.quantity("voltage", "voltage")
    nominal.finish()
    step = top.quantity("step", "time", maximum=1.0)
    if step >= motor.L / motor.R:
        raise top.error("step", f"expected a step below L/R = {motor.L / motor.R:g} s, where forward "
                        f"Euler's first entry 1 - T*R/L stays positive; got {step:g} s")

    acc = top.section("accuracy")
    accuracy = ChannelAccuracy(*(acc.quantity(k, "ratio", maximum=1.0) for k in ("current", "speed", "position")))
    acc.finish()
    if not measuring_system_identifiable(accuracy.as_tuple()):
        raise ProfileError(source, "accuracy", f"the channels' accuracies must add up to less than 1 "
                           f"(eq. 17); they add up to {sum(accuracy.as_tuple()):g}")

    crit = top.section("criterion")
    gamma = crit.quantity("gamma", "ratio", minimum=-math.inf, strict=False, maximum=math.inf)
    omega_min = crit.quantity("omega_min", "speed")
    crit.finish()

    lim = top.section("limits")
    limits = Limits(lim.quantity("current", "current"), lim.quantity("voltage", "voltage"),
                    lim.quantity("speed", "speed"))
    lim.finish()

    dec = top.section("decision", required=False)
    decision = DecisionSettings()
    if dec is not None:
        window = dec.integer("window", 1, 100_000, decision.window)
        decision = DecisionSettings(
            window=window,
            raise_count=dec.integer("raise_count", 1, window, min(decision.raise_count, window)),
            clear_count=dec.integer("clear_count", 1, 10_000_000, decision.clear_count),
        )
        dec.finish()

    frames_section = top.section("frames", required=False)
    frames = None
    if frames_section is not None:
        frames = _frames(frames_section, node_id, path or Path(source))

    trajectory = top.text("trajectory", "cnc")
    if trajectory not in PRESETS:
        raise top.error("trajectory", f"expected one of {', '.join(PRESETS)}, got {trajectory!r}")
    calibration = top.section("calibration", required=False)  # tolerance bands, used by `calibrate` only
    tolerances = Tolerances() if calibration is None else _tolerances(calibration)
    top.finish()
    return DriveProfile(
        name=name, node_id=node_id, motor=motor, nominal_speed=nominal_speed,
        nominal_voltage=nominal_voltage, step=step, accuracy=accuracy, gamma=gamma,
        omega_min=omega_min, limits=limits, decision=decision, frames=frames,
        trajectory=trajectory, tolerances=tolerances, source=source,
    )


def load_profile(path: str | Path) -> DriveProfile:
    """One profile file."""
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ProfileError(source, "", f"cannot read: {err.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ProfileError(source, "", f"not valid YAML: {err}") from None
    return parse_profile(data, source, path)


def profile_files(paths: Iterable[str | Path]) -> list[Path]:
    """The profile files named by ``paths``: files as given, folders by suffix, sorted."""
    files: list[Path] = []
    for path in map(Path, paths):
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.suffix in PROFILE_SUFFIXES and p.is_file())
            if not found:
                raise ProfileError(str(path), "", f"folder holds no profile ({', '.join(PROFILE_SUFFIXES)})")
            files.extend(found)
        elif path.exists():
            files.append(path)
        else:
            raise ProfileError(str(path), "", "no such file or folder")
    return files


def load_profiles(paths: Iterable[str | Path]) -> list[DriveProfile]:
    """Every profile named by ``paths``; drive names and node ids must be unique."""
    profiles = [load_profile(p) for p in profile_files(paths)]
    for attribute in ("name", "node_id"):
        seen: dict[object, DriveProfile] = {}
        for profile in profiles:
            value = getattr(profile, attribute)
            if value in seen:
                raise ProfileError(profile.source, attribute,
                                   f"{value!r} is already used by {seen[value].source}")
            seen[value] = profile
    return profiles
