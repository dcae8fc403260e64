"""``dcdiag-daemon profile new NAME --node N [--dbc F]``: a commented profile to fill in.

The scaffold is a valid profile (``check`` reads it) whose motor values are
placeholders of a small feed drive, each marked for replacement: by the data
sheet, then by ``identify --write`` from a recorded move, and gamma by
``calibrate --write``.  With ``--dbc`` the frame layout names that file's
signals where their names say their role, and lists them all in a comment.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
from pathlib import Path

from ..codec import SHIPPED_DBC, load_dbc
from ..core.criterion import Criterion
from ..core.profile import ChannelAccuracy, DriveProfile, Limits, MotorParameters
from ..errors import ConfigurationError, UsageError
from ..exitcodes import EXIT_OK

PROVISIONAL_RATIO = 1.6
"""The provisional gamma is the eq. 19 value at omega*/omega^ = 1.6 (calibrate replaces it)."""
PLACEHOLDER = MotorParameters(R=1.0, L=8e-3, kE=0.3, kM=0.3, J=1e-3, kfr=1e-4)
SHIPPED_ROLES = {"current": "TPDO2.CurrentActual", "speed": "TPDO1.VelocityActual",
                 "position": "TPDO1.PositionActual", "planned_speed": "TPDO2.VelocityDemand",
                 "voltage": "TPDO2.VoltageActual"}
ROLE_WORDS = {"current": ("current",), "planned_speed": ("demand", "target", "setpoint", "planned"),
              "speed": ("velocityactual", "speed", "velocity", "vel"), "position": ("position", "angle", "pos"),
              "voltage": ("voltage",)}
"""Words in a signal's name that say its role, tried in this order (a planned speed before the speed)."""


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser("profile", help="write a profile scaffold for a new drive",
                                   description="Profiles of drives: `profile new` writes a commented one to fill in.")
    actions = parser.add_subparsers(title="actions", metavar="ACTION")
    new = actions.add_parser("new", help="write NAME.yaml, a commented profile to fill in",
                             description="Write a commented profile for a new drive: placeholders to replace with "
                             "the data sheet, then `identify --write` and `calibrate --write`.")
    new.add_argument("name", metavar="NAME", help="the drive's name; the file is NAME.yaml")
    new.add_argument("--node", type=lambda t: int(t, 0), required=True, metavar="N", help="CANopen node id (1-127)")
    new.add_argument("--dbc", metavar="F", help="the drive's DBC file (default: the shipped CiA 402 layout, "
                     "copied beside the profile)")
    new.add_argument("--output", metavar="FILE", help="where to write (default NAME.yaml here)")
    parser.set_defaults(run=lambda args: parser.error("name an action: new"))
    new.set_defaults(run=_do_new)


def provisional_gamma(motor: MotorParameters, speed: float, step: float, h: float) -> float:
    profile = DriveProfile(name="scaffold", node_id=1, motor=motor, nominal_speed=speed, nominal_voltage=48.0,
                           step=step, accuracy=ChannelAccuracy(h, h, h / 2), gamma=0.0, omega_min=8.0,
                           limits=Limits(10.0, 60.0, 200.0))
    return Criterion.from_profile(profile).evaluate(speed, PROVISIONAL_RATIO * speed)[1]


def guess_roles(dbc: str) -> tuple[dict[str, str], list[str]]:
    """Role -> MESSAGE.SIGNAL by the signals' names, and every signal of the file."""
    try:
        db = load_dbc(dbc)
    except Exception as err:  # noqa: BLE001 - cantools raises several kinds for a bad file
        raise ConfigurationError(f"{dbc}: not a DBC file cantools reads: {err}") from None
    signals = [f"{m.name}.{s.name}" for m in db.messages for s in m.signals]
    roles = {}
    for role, words in ROLE_WORDS.items():
        for word in words:
            match = next((s for s in signals if word in re.sub(r"[^a-z]", "", s.lower())
                          and s not in roles.values()), None)
            if match:
                roles[role] = match
                break
    return roles, signals


def scaffold(name: str, node: int, dbc_line: str, roles: dict[str, str], signals: list[str]) -> str:
    m = PLACEHOLDER
    gamma = provisional_gamma(m, 150.0, 1e-3, 0.01)
    missing = [r for r in ("current", "speed", "position", "planned_speed") if r not in roles]
    layout = []
    for role in ("current", "speed", "position", "planned_speed", "voltage"):
        if role in roles:
            layout.append(f"  {role}: {roles[role]}")
        elif role == "voltage":
            layout.append("  # voltage: MESSAGE.SIGNAL    # the armature voltage: identify and the estimator need it")
    listing = [f"#   {s}" for s in signals]
    if missing:
        raise UsageError(f"the DBC file names no signal for {', '.join(missing)} by its name; its signals: "
                         + ", ".join(signals))
    return "\n".join([
        f"# Drive profile of {name}: a scaffold written by `dcdiag-daemon profile new`.",
        "# Every value marked FILL IN is a placeholder of a small feed drive, not of yours:",
        "#   1. the motor's data sheet: R, L, kE (= kM in SI units), limits, nominal speed and voltage;",
        "#   2. record a commissioning move (`candump -L can0 > move.log`) and run",
        f"#      `dcdiag-daemon identify move.log --profile {name}.yaml --write` for R, L, kE, kM, J, kfr;",
        f"#   3. `dcdiag-daemon calibrate {name}.yaml --write` for gamma; 4. `dcdiag-daemon check {name}.yaml`.",
        f"name: {name}",
        f"node_id: {node}",
        "motor:                    # FILL IN (data sheet, then identify --write)",
        f"  R: {m.R:g} ohm",
        f"  L: {m.L * 1e3:g} mH",
        f"  kE: {m.kE:g} V*s/rad",
        f"  kM: {m.kM:g} Nm/A",
        f"  J: {m.J:g} kg*m^2        # rotor plus everything the axis moves, reduced to the shaft",
        f"  kfr: {m.kfr:g} N*m*s/rad   # viscous friction of the whole axis",
        "nominal:                  # FILL IN",
        "  speed: 150 rad/s",
        "  voltage: 48 V",
        "step: 1 ms                # the telemetry and judging step T (the SYNC period)",
        "accuracy:                 # FILL IN: relative accuracy h of each channel (eq. 8)",
        "  current: 0.01",
        "  speed: 0.01",
        "  position: 0.005",
        "criterion:",
        f"  # Provisional: the eq. 19 value at omega*/omega^ = {PROVISIONAL_RATIO:g}; choose it by simulation",
        "  # with `dcdiag-daemon calibrate --write` once the motor is identified.",
        f"  gamma: {gamma:.3g}",
        "  omega_min: 8 rad/s      # below this the drive counts as at rest",
        "limits:                   # FILL IN: the drive's technical limits",
        "  current: 10 A",
        "  voltage: 60 V",
        "  speed: 200 rad/s",
        "frames:",
        f"  dbc: {dbc_line}",
        "  id_offset: node_id      # added to the DBC frame ids (CANopen: 0x180 + node id)",
        *layout,
        "  sync: true              # a SYNC frame (0x080) opens each step",
        *(["# The DBC file's signals:"] + listing if listing else []),
        "trajectory: cnc           # what `calibrate` and `simulate` play for this axis",
        "",
    ])


def _do_new(args: argparse.Namespace) -> int:
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", args.name):
        raise UsageError(f"NAME must be letters, digits, '-', '_' or '.', got {args.name!r}")
    if not 1 <= args.node <= 127:
        raise UsageError(f"--node must be a CANopen node id from 1 to 127, got {args.node}")
    out = Path(args.output or f"{args.name}.yaml")
    if out.exists():
        raise UsageError(f"{out} exists; not overwriting it")
    if args.dbc:
        if not Path(args.dbc).is_file():
            raise UsageError(f"--dbc {args.dbc}: no such file")
        roles, signals = guess_roles(args.dbc)
        relative = os.path.relpath(Path(args.dbc).resolve(), out.resolve().parent)
        dbc_line = str(Path(args.dbc).resolve()) if relative.startswith("..") else relative
    else:
        roles, signals, dbc_line = dict(SHIPPED_ROLES), [], SHIPPED_DBC.name
        beside = out.resolve().parent / SHIPPED_DBC.name
        if not beside.exists():
            shutil.copy(SHIPPED_DBC, beside)
            print(f"copied the shipped layout to {beside}")
    out.write_text(scaffold(args.name, args.node, dbc_line, roles, signals), encoding="utf-8")
    print(f"wrote {out}: fill in what is marked FILL IN, then identify, calibrate and check it")
    return EXIT_OK
