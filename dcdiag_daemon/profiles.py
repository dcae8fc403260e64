"""Loading drive profiles (``drives/*.yaml``): validate once, at the edge.

Every error names the file, the key and what was expected; unknown keys are
errors (with the nearest known key as a suggestion), so a misspelt key can
never silently fall back to a default.  The file is read within bounds
(yamlfile.py); every number must be finite and normal.
"""

from __future__ import annotations

import difflib
import math
import stat
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from .core.measuring import measuring_system_identifiable
from .core.trajectory import PRESETS
from .core.profile import (
    CRITERION_SPEEDS,
    ChannelAccuracy,
    DecisionSettings,
    DriveProfile,
    FrameLayout,
    Limits,
    MotorParameters,
    SYNC_COUNTER_MAX,
    SignalRef,
    Tolerances,
)
from .errors import ProfileError
from .units import UnitError, parse_quantity, with_article
from .yamlfile import file_kind, load_yaml

PROFILE_SUFFIXES = (".yaml", ".yml")
MAX_DBC_BYTES = 16 << 20
"""A whole vehicle's DBC is a few MiB; cantools reads it whole."""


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
                # a misspelling of it is the likelier mistake than leaving it out
                for typo in difflib.get_close_matches(name, [str(k) for k in self.data if k not in self.used]):
                    raise self.error(typo, f"unknown key; did you mean {name}?")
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
            raise self.error(name, f"expected {with_article(quantity)} {bound}{upper} (SI units), "
                             f"got {_shown(value)}")
        if number != 0.0 and abs(number) < sys.float_info.min:
            raise self.error(name, f"{number:g} is below the smallest normal number ({sys.float_info.min:g}): "
                             "no physical value, and arithmetic on it loses its digits")
        return number

    def integer(self, name: str, minimum: int, maximum: int, default: Any = ...) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int) or not minimum <= value <= maximum:
            raise self.error(name, f"expected a whole number from {minimum} to {maximum}, got {_shown(value)}")
        return value

    def text(self, name: str, default: Any = ...) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str) or not value.strip():
            raise self.error(name, f"expected a non-empty string, got {value!r}")
        return value

    def finish(self) -> None:
        unknown = sorted(set(map(str, self.data)) - self.used)
        if unknown:
            nearest = difflib.get_close_matches(unknown[0], sorted(self.used), n=1)
            hint = f"did you mean {nearest[0]}?" if nearest else f"expected one of: {', '.join(sorted(self.used))}"
            raise self.error(unknown[0], f"unknown key; {hint}")


def _shown(value: Any) -> str:
    """``value`` as an error quotes it: a 400-digit number by its size, not its digits."""
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:20]}... ({len(text)} characters)"


def _factor(value: Any) -> float | None:
    """A finite float from a YAML number, else None (a bool, text, a number beyond float's range)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        number = float(value)
    except OverflowError:
        return None
    return number if math.isfinite(number) else None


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
        band = [_factor(x) for x in value] if isinstance(value, (list, tuple)) and len(value) == 2 else [None]
        if None in band:
            raise s.error(name, f"expected [low, high] finite factors, got {_shown(value)}")
        values[name] = (band[0], band[1])
    for name in ("copper_tempco", "warm_up"):
        value = s.raw(name, getattr(defaults, name))
        number = _factor(value)
        if number is None:
            raise s.error(name, f"expected a finite number, got {_shown(value)}")
        values[name] = number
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
    try:
        dbc_stat = dbc_path.stat()
    except OSError as err:
        raise s.error("dbc", f"expected a DBC file (relative to the profile); {dbc_path}: {err.strerror}") from None
    if not stat.S_ISREG(dbc_stat.st_mode):  # cantools would wait on a FIFO for ever
        raise s.error("dbc", f"{dbc_path} is not a regular file but {file_kind(dbc_stat.st_mode)}")
    if dbc_stat.st_size > MAX_DBC_BYTES:
        raise s.error("dbc", f"{dbc_path} is larger than {MAX_DBC_BYTES >> 20} MiB: no DBC of one machine")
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
        tolerance=None if s.raw("tolerance", None) is None else s.quantity("tolerance", "time", strict=False),
        sync_counter=s.integer("sync_counter", 2, SYNC_COUNTER_MAX, default=SYNC_COUNTER_MAX),
    )
    if "sync_counter" in s.data and not sync:
        raise s.error("sync_counter", "is the SYNC frame's counter: give it with sync: true, or leave it out")
    if layout.tolerance is not None and layout.tolerance >= layout.timeout:
        raise s.error("tolerance", f"expected a time below frames.timeout ({layout.timeout * 1e3:g} ms): a step "
                      f"later than that is silence, not late; got {_shown(s.data['tolerance'])}")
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
    if motor.kfr > 0.0 and step >= motor.J / motor.kfr:
        raise top.error("step", f"expected a step below J/kfr = {motor.J / motor.kfr:g} s, where forward "
                        f"Euler's speed entry 1 - T*kfr/J stays positive; got {step:g} s")

    acc = top.section("accuracy")
    accuracy = ChannelAccuracy(*(acc.quantity(k, "ratio", maximum=1.0) for k in ("current", "speed", "position")))
    acc.finish()
    if not measuring_system_identifiable(accuracy.as_tuple()):
        raise ProfileError(source, "accuracy", f"the channels' accuracies must add up to less than 1 "
                           f"(eq. 17); they add up to {sum(accuracy.as_tuple()):g}")

    crit = top.section("criterion")
    gamma = crit.quantity("gamma", "ratio", minimum=-math.inf, strict=False, maximum=math.inf)
    omega_min = crit.quantity("omega_min", "speed")
    criterion_speed = crit.text("speed", "reading")
    if criterion_speed not in CRITERION_SPEEDS:
        raise crit.error("speed", f"expected one of {', '.join(CRITERION_SPEEDS)} (omega^(k) of eq. 19: "
                         f"the state estimator's or the raw reading), got {criterion_speed!r}")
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
        trajectory=trajectory, tolerances=tolerances, source=source, criterion_speed=criterion_speed,
    )


def load_profile(path: str | Path) -> DriveProfile:
    """One profile file, read within bounds: a FIFO, a huge file, an alias bomb are errors, not hangs."""
    path = Path(path)
    return parse_profile(load_yaml(path), str(path), path)


def profile_files(paths: Iterable[str | Path]) -> list[Path]:
    """The profile files named by ``paths``: files as given, folders by suffix, sorted."""
    files: list[Path] = []
    for path in map(Path, paths):
        try:
            if path.is_dir():
                # a FIFO or a folder named *.yaml inside is listed, and refused when read
                found = sorted(p for p in path.iterdir() if p.suffix in PROFILE_SUFFIXES)
                if not found:
                    raise ProfileError(str(path), "", f"folder holds no profile ({', '.join(PROFILE_SUFFIXES)})")
                files.extend(found)
            elif path.exists():
                files.append(path)
            else:
                raise ProfileError(str(path), "", "no such file or folder")
        except OSError as err:  # a folder of mode 000, or one on the way to it
            raise ProfileError(str(path), "", f"cannot read: {err.strerror}") from None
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
