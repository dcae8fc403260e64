"""Quantities in profiles: a bare number in SI units, or a string with a unit.

A drive engineer copies values from a data sheet: ``L: 6.82 mH``,
``nominal_speed: 1500 rpm``.  Each key accepts the units of its own quantity
only, so a value in the wrong unit is an error instead of a silent mistake.
"""

from __future__ import annotations

import math
import re

from .errors import ConfigurationError

_PREFIXES = {"": 1.0, "k": 1e3, "m": 1e-3, "u": 1e-6, "µ": 1e-6, "μ": 1e-6}

# quantity -> {unit spelling: factor to SI}; spellings taking SI prefixes are
# listed in _PREFIXABLE.
QUANTITIES: dict[str, dict[str, float]] = {
    "resistance": {"ohm": 1.0, "Ω": 1.0},
    "inductance": {"H": 1.0},
    "voltage": {"V": 1.0},
    "current": {"A": 1.0},
    "time": {"s": 1.0},
    "speed": {"rad/s": 1.0, "rpm": 2.0 * math.pi / 60.0},
    "torque": {"Nm": 1.0, "N*m": 1.0, "N·m": 1.0},
    "torque constant": {"V*s/rad": 1.0, "V·s/rad": 1.0, "Vs/rad": 1.0, "Nm/A": 1.0, "N*m/A": 1.0, "N·m/A": 1.0},
    "inertia": {"kg*m^2": 1.0, "kg·m²": 1.0, "kgm2": 1.0, "kg*m2": 1.0},
    "friction": {"N*m*s/rad": 1.0, "N·m·s/rad": 1.0, "Nms/rad": 1.0},
    "ratio": {"": 1.0, "%": 0.01},
}
_PREFIXABLE = {"ohm", "Ω", "H", "V", "A", "s"}

_QUANTITY_RE = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(\S*)\s*$")


class UnitError(ConfigurationError, ValueError):
    """A value that is not a number, or not in a unit of its quantity."""


def accepted_units(quantity: str) -> str:
    """The unit spellings a key of this quantity takes, for error messages."""
    units = [u or "(none)" for u in QUANTITIES[quantity]]
    prefixed = [u for u in QUANTITIES[quantity] if u in _PREFIXABLE]
    hint = f", with prefixes k, m, u on {', '.join(prefixed)}" if prefixed else ""
    return ", ".join(units) + hint


def with_article(noun: str) -> str:
    """"a resistance", "an inductance"."""
    return f"{'an' if noun[:1] in 'aeiou' else 'a'} {noun}"


def parse_quantity(value: object, quantity: str) -> float:
    """The value in SI units; raises UnitError saying what was expected."""
    if isinstance(value, bool):
        raise UnitError(f"expected a number or {with_article(quantity)} with a unit, got {value!r}")
    if isinstance(value, int):
        try:
            return float(value)
        except OverflowError:  # a whole number of hundreds of digits
            raise UnitError(f"a number of {len(str(abs(value)))} digits is beyond any {quantity}") from None
    if isinstance(value, float):
        return value
    if not isinstance(value, str):
        raise UnitError(f"expected a number or {with_article(quantity)} with a unit, got {value!r}")
    match = _QUANTITY_RE.match(value)
    if not match:
        raise UnitError(f"expected a number and a unit ({accepted_units(quantity)}), got {value!r}")
    number, unit = float(match.group(1)), match.group(2)
    units = QUANTITIES[quantity]
    if not unit:  # "1e-3": YAML 1.1 reads an exponent without a dot as a string
        return number
    if unit in units:
        return number * units[unit]
    for prefix, factor in _PREFIXES.items():
        base = unit[len(prefix):]
        if prefix and unit.startswith(prefix) and base in units and base in _PREFIXABLE:
            return number * factor * units[base]
    raise UnitError(f"unit {unit!r} is not {with_article(quantity)}; expected one of: {accepted_units(quantity)}")
