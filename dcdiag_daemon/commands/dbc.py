"""``dcdiag-daemon dbc PROFILE... [-o FILE]``: the DBC of this machine's bus, every COB-ID real.

A profile's DBC describes a drive's frames at node 0 (CANopen's 0x180 of
TPDO1) and its ``id_offset`` moves them onto the bus (0x181 for node 1).
cantools, SavvyCAN or any DBC tool reads a bus by the ids on it, so this
writes one message per drive and frame at the COB-ID the daemon reads it
at, named after the drive (``TPDO1_x_axis``), with the daemon's alarm frame
at 0x080 + its node id, its heartbeat at 0x700 + its node id, and SYNC where
a drive uses it.
"""

from __future__ import annotations

import argparse
import copy
import re
import sys

from cantools.database import Database
from cantools.database.can import Message, Node

from ..codec import SHIPPED_DBC, SYNC_ID, DEFAULT_NODE_ID, alarm_can_id, heartbeat_can_id, load_dbc
from ..core.profile import DriveProfile
from ..errors import ProfileError
from ..exitcodes import EXIT_OK
from ..profiles import load_profiles
from . import add_command, check_output_path
from .check import validate_for_the_bus
from .run import node_id

DAEMON_NODE = "Dcdiag"


def add_subparser(subparsers) -> None:
    parser = add_command(
        subparsers, "dbc", _do_dbc, "write the DBC of this machine's bus (every drive's real COB-IDs)",
        "Write one DBC for the drives of these profiles as they are on the bus: each drive's "
        "frames at their COB-IDs (DBC id + id_offset), the daemon's alarm frame at 0x080 + its node id, "
        "its heartbeat at 0x700 + its node id, and SYNC where a drive uses it, so that cantools decode or any "
        "DBC tool reads the whole bus.")
    parser.add_argument("profiles", nargs="+", metavar="PROFILE", help="profile file or folder")
    parser.add_argument("-o", "--output", metavar="FILE", help="write it here (default: standard output)")
    parser.add_argument("--node-id", type=node_id, default=DEFAULT_NODE_ID, metavar="N",
                        help=f"the daemon's node id, as given to it (default {DEFAULT_NODE_ID:#x})")


def identifier(text: str) -> str:
    """``text`` as a DBC name (a C identifier): x-axis -> x_axis."""
    name = re.sub(r"\W", "_", text)
    return name if re.match(r"[A-Za-z_]", name) else f"_{name}"


def machine_database(profiles: list[DriveProfile], daemon_node_id: int) -> Database:
    """The DBC of the bus these drives and the daemon share."""
    messages, nodes = [], [Node(DAEMON_NODE, comment=f"dcdiag-daemon, node {daemon_node_id}")]
    for profile in profiles:
        layout = profile.frames
        if layout is None:
            raise ProfileError(profile.source, "frames", "is required to describe a drive's frames on the bus")
        node = identifier(profile.name)
        nodes.append(Node(node, comment=f"{profile.name}, node {profile.node_id} ({profile.source})"))
        db = load_dbc(layout.dbc)
        for name in sorted({ref.message for ref in layout.roles().values()}):
            message = db.get_message_by_name(name)
            can_id = message.frame_id + layout.id_offset
            messages.append(_moved(message, can_id, f"{name}_{node}", node, DAEMON_NODE,
                                   f"{name} of {profile.name} at COB-ID {can_id:#x}"))
    shipped = load_dbc(str(SHIPPED_DBC))
    if any(p.frames is not None and p.frames.sync for p in profiles):
        sync = shipped.get_message_by_frame_id(SYNC_ID)
        messages.append(_moved(sync, SYNC_ID, sync.name, None, None, sync.comment))
    alarm = shipped.get_message_by_name("DcdiagAlarm")
    can_id = alarm_can_id(daemon_node_id)
    messages.append(_moved(alarm, can_id, alarm.name, DAEMON_NODE, None,
                           f"dcdiag alarms, EMCY framing at COB-ID {can_id:#x} (0x080 + node {daemon_node_id})"))
    heartbeat = shipped.get_message_by_name("DcdiagHeartbeat")
    can_id = heartbeat_can_id(daemon_node_id)
    messages.append(_moved(heartbeat, can_id, heartbeat.name, DAEMON_NODE, None,
                           f"dcdiag heartbeat (CiA 301) at COB-ID {can_id:#x} (0x700 + node {daemon_node_id}): "
                           "boot-up at start, then its NMT state every --heartbeat-ms"))
    return Database(messages=sorted(messages, key=lambda m: m.frame_id), nodes=nodes)


def _moved(message: Message, frame_id: int, name: str, sender: str | None, receiver: str | None,
           comment: str | None) -> Message:
    """A copy of ``message`` at ``frame_id`` under ``name``, sent by ``sender``, its signals read by ``receiver``."""
    signals = copy.deepcopy(message.signals)
    for signal in signals:
        signal.receivers = [receiver] if receiver else []
    return Message(frame_id=frame_id, name=name, length=message.length, signals=signals, comment=comment,
                   senders=[sender] if sender else [], is_extended_frame=message.is_extended_frame,
                   cycle_time=message.cycle_time)


def _do_dbc(args: argparse.Namespace) -> int:
    profiles = load_profiles(args.profiles)
    validate_for_the_bus(profiles)  # every message and signal there, no two drives on one frame signal
    if args.output:
        check_output_path(args.output, "--output")
    text = machine_database(profiles, args.node_id).as_dbc_string()
    if args.output:
        with open(args.output, "w", encoding="utf-8") as f:
            f.write(text)
        print(f"wrote the DBC of {len(profiles)} drives to {args.output}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return EXIT_OK
