"""Frame decoding and alarm encoding, against cantools as the independent reference."""

import math
import struct

import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dcdiag_daemon.codec import (
    SHIPPED_DBC,
    FrameDecoder,
    MalformedFrame,
    encode_alarm,
    route_key,
)
from dcdiag_daemon.core.profile import FrameLayout, SignalRef
from dcdiag_daemon.profiles import ProfileError, load_profiles

from .conftest import DRIVES, make_profile

DB = cantools.database.load_file(str(DRIVES / "dcdiag.dbc"))


@pytest.fixture(scope="module")
def examples():
    profiles = load_profiles([DRIVES])
    return profiles, FrameDecoder(profiles)


def test_shipped_dbc_is_the_one_in_the_package():
    assert SHIPPED_DBC.read_bytes() == (DRIVES / "dcdiag.dbc").read_bytes()


def test_filters_name_exactly_the_frames_of_the_example_drives(examples):
    _, decoder = examples
    # TPDO1 = 0x180 + node, TPDO2 = 0x280 + node for nodes 1-3, and SYNC 0x080
    assert decoder.filter_ids() == sorted(
        [(0x080, False)] + [(base + n, False) for base in (0x180, 0x280) for n in (1, 2, 3)])
    assert all(route.precompiled for route in decoder.routes.values())


@given(st.binary(min_size=8, max_size=8))
def test_precompiled_decoding_equals_cantools(data):
    profiles = load_profiles([DRIVES / "y-axis.yaml"])
    decoder = FrameDecoder(profiles)
    for base, name in ((0x180, "TPDO1"), (0x280, "TPDO2")):
        route = decoder.routes[route_key(base + 2, False)]
        expected = DB.get_message_by_name(name).decode(data, decode_choices=False)
        got = decoder.decode(route, data)
        signal_of = {"position": "PositionActual", "speed": "VelocityActual", "current": "CurrentActual",
                     "planned_speed": "VelocityDemand", "voltage": "VoltageActual"}
        for target, value in zip(route.targets, got):
            assert value == pytest.approx(expected[signal_of[target.role]], rel=1e-12, abs=1e-12)


def test_a_known_frame_by_hand(examples):
    _, decoder = examples
    # VelocityActual 150 rad/s = 1_500_000 raw (x 1e-4); PositionActual -2 rad = -20_000 raw
    data = struct.pack("<ii", -20_000, 1_500_000)
    route = decoder.routes[0x181]
    assert {t.role: v for t, v in zip(route.targets, decoder.decode(route, data))} == pytest.approx(
        {"position": -2.0, "speed": 150.0})


def test_wrong_length_is_malformed(examples):
    _, decoder = examples
    with pytest.raises(MalformedFrame) as err:
        decoder.decode(decoder.routes[0x181], b"\x00" * 7)
    assert err.value.kind == "length"


CUSTOM_DBC = """\
VERSION ""
NS_ :
BS_:
BU_: D
BO_ 291 Odd: 8 D
 SG_ Speed : 7|16@0- (0.01,0) [-300|300] "rad/s" Vector__XXX
 SG_ Current : 16|12@1- (0.05,0) [-100|100] "A" Vector__XXX
 SG_ Planned : 32|32@1- (1,0) [-400|400] "rad/s" Vector__XXX
BO_ 292 Pos: 4 D
 SG_ Angle : 0|32@1- (0.001,0) [-1000|1000] "rad" Vector__XXX
SIG_VALTYPE_ 291 Planned : 1;
"""


def custom_profile(tmp_path, **roles):
    path = tmp_path / "custom.dbc"
    path.write_text(CUSTOM_DBC)
    refs = dict(current=SignalRef("Odd", "Current"), speed=SignalRef("Odd", "Speed"),
                position=SignalRef("Pos", "Angle"), planned_speed=SignalRef("Odd", "Planned"), voltage=None)
    refs.update(roles)
    layout = FrameLayout(dbc=str(path), id_offset=0, sync=False, timeout=0.05, **refs)
    return make_profile(frames=layout, source=str(tmp_path / "custom.yaml"))


def test_big_endian_non_aligned_and_float_signals_decode_like_cantools(tmp_path):
    decoder = FrameDecoder([custom_profile(tmp_path)])
    message = cantools.database.load_string(CUSTOM_DBC).get_message_by_name("Odd")
    data = message.encode({"Speed": -123.45, "Current": 12.5, "Planned": 250.0})
    route = decoder.routes[291]
    assert not route.precompiled  # a 12-bit signal: cantools decodes it
    got = {t.role: v for t, v in zip(route.targets, decoder.decode(route, data))}
    assert got == pytest.approx({"speed": -123.45, "current": 12.5, "planned_speed": 250.0})


def test_non_finite_and_out_of_range_values_are_malformed(tmp_path):
    decoder = FrameDecoder([custom_profile(tmp_path)])
    route = decoder.routes[291]
    speed_ok = struct.pack(">h", 100)  # big-endian Speed in bytes 0-1: 1.00 rad/s
    nan = speed_ok + b"\x00\x00" + struct.pack("<f", math.nan)
    with pytest.raises(MalformedFrame) as err:
        decoder.decode(route, nan)
    assert err.value.kind == "non_finite"
    too_fast = speed_ok + b"\x00\x00" + struct.pack("<f", 401.0)  # DBC range of Planned is [-400, 400]
    with pytest.raises(MalformedFrame) as err:
        decoder.decode(route, too_fast)
    assert err.value.kind == "out_of_range"


def test_precompiled_values_are_checked_only_where_the_raw_range_exceeds_the_dbc_range(tmp_path, examples):
    _, shipped = examples
    # int32 x 1e-4 and int16 x 0.01: every raw value lies in the shipped DBC ranges
    assert not any(route.checked for route in shipped.routes.values())
    decoder = FrameDecoder([custom_profile(tmp_path)])
    route = decoder.routes[292]  # Pos.Angle: int32 x 0.001 within [-1000, 1000]
    assert route.precompiled and route.checked
    with pytest.raises(MalformedFrame) as err:
        decoder.decode(route, struct.pack("<i", 1_000_001))
    assert err.value.kind == "out_of_range"


def test_missing_message_or_signal_names_profile_key_and_dbc(tmp_path):
    with pytest.raises(ProfileError) as err:
        FrameDecoder([custom_profile(tmp_path, speed=SignalRef("Nope", "Speed"))])
    assert err.value.key == "frames.speed" and "no message 'Nope'" in str(err.value)
    with pytest.raises(ProfileError, match=r"frames.current: no signal 'Amps' in message Odd of .*custom.dbc"):
        FrameDecoder([custom_profile(tmp_path, current=SignalRef("Odd", "Amps"))])


def test_a_profile_without_frames_cannot_be_judged_on_a_bus():
    with pytest.raises(ProfileError, match="frames: is required"):
        FrameDecoder([make_profile()])


@pytest.mark.parametrize(
    "drive, fault, metric, counter, active, expected",
    [
        (2, 1, -math.inf, 3, True, {"ErrorCode": 0xFF01, "ErrorRegister": 0x81, "DriveId": 2,
                                     "Fault": "unidentifiable", "Metric": -32.768, "Counter": 3}),
        (1, 0, 0.6435, 300, False, {"ErrorCode": 0, "ErrorRegister": 0, "DriveId": 1,
                                     "Fault": "cleared", "Metric": 0.644, "Counter": 44}),
        (7, 4, math.nan, 0, True, {"ErrorCode": 0xFF04, "ErrorRegister": 0x81, "DriveId": 7,
                                    "Fault": "no_data", "Metric": 0.0, "Counter": 0}),
    ],
)
def test_alarm_frames_decode_with_cantools_from_the_shipped_dbc(drive, fault, metric, counter, active, expected):
    data = encode_alarm(drive, fault, metric, counter, active)
    decoded = DB.decode_message("DcdiagAlarm", data)
    decoded = {k: str(v) if k == "Fault" else round(v, 6) for k, v in decoded.items()}
    assert decoded == expected
    assert DB.get_message_by_name("DcdiagAlarm").frame_id == 0x0FE  # 0x080 + default node id 0x7E


def test_the_fault_value_table_of_the_dbc_matches_the_fault_kinds():
    from dcdiag_daemon.core.decision import FaultKind

    choices = DB.get_message_by_name("DcdiagAlarm").get_signal_by_name("Fault").choices
    assert {int(k): str(v) for k, v in choices.items()} == {k.value: k.label for k in FaultKind}
