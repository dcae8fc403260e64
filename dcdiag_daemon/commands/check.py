"""``dcdiag-daemon check PATH...``: validate drive profiles and summarise them.

A profile check calls ok is one the daemon, ``replay`` and ``simulate`` start
with: it builds what they build from it (the frame decoder over its DBC, the
frame encoder), so that each error they would meet comes here first.
"""

from __future__ import annotations

import argparse

from ..core.criterion import Criterion
from ..core.measuring import det_c_lower, det_c_upper
from ..codec import EXTENDED, FrameDecoder, MalformedFrame
from ..core.profile import DriveProfile, profile_warnings
from ..errors import ProfileError
from ..exitcodes import EXIT_OK
from ..profiles import load_profiles
from ..simulated_frames import FrameEncoder
from . import add_command


def add_subparser(subparsers) -> None:
    parser = add_command(
        subparsers, "check", _do_check, "validate drive profiles",
        "Validate drive profiles (files, or folders of *.yaml) and print a summary "
        "of each. Exits 0 when all are valid, 78 (EX_CONFIG) on the first error, naming file and key.")
    parser.add_argument("paths", nargs="+", metavar="PATH", help="profile file or folder")


def validate_for_the_bus(profiles: list[DriveProfile]) -> FrameDecoder:
    """The frame decoder of ``profiles`` (the daemon's and replay's), once every frame decodes and encodes.

    Raises the ProfileError the daemon, replay or simulate would raise: a
    message or signal the DBC lacks, a COB-ID beyond 11 bits, two drives on
    one signal of a frame, a frame that cantools cannot encode.
    """
    decoder = FrameDecoder(profiles)
    for route in decoder.routes.values():
        try:
            decoder.decode(route, bytes(route.length))
        except MalformedFrame:  # all-zero bytes may lie outside a signal's range: content, not layout
            pass
        except Exception as err:  # noqa: BLE001 - whatever breaks decoding breaks it for every frame
            drive = profiles[route.targets[0].drive]
            raise ProfileError(drive.source, "frames", f"{route.message} does not decode: {err}") from None
    for profile in profiles:
        FrameEncoder(profile)
    return decoder


def cob_ids(decoder: FrameDecoder, drive: int) -> list[str]:
    """"TPDO1 0x181", ... of the frames the decoder reads for drive number ``drive``."""
    ids = sorted((key & ~EXTENDED, route.message) for key, route in decoder.routes.items()
                 if any(t.drive == drive for t in route.targets))
    return [f"{name} {can_id:#05x}" for can_id, name in ids]


def summary(profile: DriveProfile, frame_ids: list[str] | None = None) -> list[str]:
    """The lines ``check`` prints for one valid profile; ``frame_ids`` its frames' (``cob_ids``)."""
    m, h = profile.motor, profile.accuracy.as_tuple()
    cruise = Criterion.from_profile(profile).evaluate(profile.nominal_speed, profile.nominal_speed)[1]
    usable = "ok" if profile.frames is not None else "ok (no frames: for figure1 and calibrate, not the bus)"
    lines = [
        f"{profile.source}: {profile.name} (node {profile.node_id}): {usable}",
        f"  motor R={m.R:g} ohm L={m.L * 1e3:g} mH kE={m.kE:g} kM={m.kM:g} J={m.J:g} kfr={m.kfr:g}; "
        f"T={profile.step * 1e3:g} ms, L/R={m.L / m.R * 1e3:.3g} ms",
        f"  det C in [{det_c_lower(h):.4f}, {det_c_upper(h):.4f}] (sum h = {sum(h):g} < 1); "
        f"gamma={profile.gamma:g}; eq. 19 at cruise {cruise:.4f}",
    ]
    if profile.frames is not None:
        f = profile.frames
        lines.append(f"  frames from {f.dbc} (id offset {f.id_offset:#x}): "
                     + ", ".join(f"{role}={ref}" for role, ref in f.roles().items()))
        if frame_ids:
            lines.append("  COB-IDs " + ", ".join(frame_ids + (["SYNC 0x080"] if f.sync else [])))
    lines.append("  " + estimator_note(profile))
    warnings = profile_warnings(profile)
    lines.extend(f"  note: {w}" for w in warnings)
    if not warnings:
        lines.append("  note: forward Euler accurate (T <= 0.15 L/R)")
    return lines


def estimator_note(profile: DriveProfile) -> str:
    """What runs on this drive beyond the readings: the state estimator needs the voltage U."""
    if not profile.has_voltage:
        return ("detectors: no frames.voltage, so no state estimator, residual, resistance or flux; "
                "eq. 19 reads the speed reading")
    source = "its estimate (criterion.speed: estimate)" if profile.judges_estimate else "the speed reading"
    return f"detectors: state estimator, residual, resistance and flux on; eq. 19 reads {source}"


def _do_check(args: argparse.Namespace) -> int:
    profiles = load_profiles(args.paths)
    framed = [p for p in profiles if p.frames is not None]
    decoder = validate_for_the_bus(framed) if framed else None
    for profile in profiles:
        ids = cob_ids(decoder, framed.index(profile)) if decoder and profile in framed else None
        print("\n".join(summary(profile, ids)))
    return EXIT_OK
