"""``dcdiag-daemon check PATH...``: validate drive profiles and summarise them."""

from __future__ import annotations

import argparse

from ..core.criterion import Criterion
from ..core.measuring import det_c_lower, det_c_upper
from ..core.profile import DriveProfile, profile_warnings
from ..exitcodes import EXIT_OK
from ..profiles import load_profiles


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        "check",
        help="validate drive profiles",
        description="Validate drive profiles (files, or folders of *.yaml) and print a summary "
        "of each. Exits 0 when all are valid, 78 (EX_CONFIG) on the first error, naming file and key.",
    )
    parser.add_argument("paths", nargs="+", metavar="PATH", help="profile file or folder")
    parser.set_defaults(run=_do_check)


def summary(profile: DriveProfile) -> list[str]:
    """The lines ``check`` prints for one valid profile."""
    m, h = profile.motor, profile.accuracy.as_tuple()
    cruise = Criterion.from_profile(profile).evaluate(profile.nominal_speed, profile.nominal_speed)[1]
    lines = [
        f"{profile.source}: {profile.name} (node {profile.node_id}): ok",
        f"  motor R={m.R:g} ohm L={m.L * 1e3:g} mH kE={m.kE:g} kM={m.kM:g} J={m.J:g} kfr={m.kfr:g}; "
        f"T={profile.step * 1e3:g} ms, L/R={m.L / m.R * 1e3:.3g} ms",
        f"  det C in [{det_c_lower(h):.4f}, {det_c_upper(h):.4f}] (sum h = {sum(h):g} < 1); "
        f"gamma={profile.gamma:g}; eq. 19 at cruise {cruise:.4f}",
    ]
    if profile.frames is not None:
        f = profile.frames
        lines.append(f"  frames from {f.dbc} (id offset {f.id_offset:#x}): "
                     + ", ".join(f"{role}={ref}" for role, ref in f.roles().items()))
    lines.append("  " + estimator_note(profile))
    warnings = profile_warnings(profile)
    lines.extend(f"  note: {w}" for w in warnings)
    if not warnings:
        lines.append("  note: forward Euler accurate (T <= 0.15 L/R)")
    return lines


def estimator_note(profile: DriveProfile) -> str:
    """What runs on this drive beyond the readings: the state estimator needs the voltage U."""
    if not profile.has_voltage:
        return ("detectors: no frames.voltage, so no state estimator (and none of the detectors on its "
                "residuals); eq. 19 reads the speed reading")
    source = "its estimate (criterion.speed: estimate)" if profile.judges_estimate else "the speed reading"
    return f"detectors: state estimator on; eq. 19 reads {source}"


def _do_check(args: argparse.Namespace) -> int:
    profiles = load_profiles(args.paths)
    for profile in profiles:
        print("\n".join(summary(profile)))
    return EXIT_OK
