"""Our candump .log reader against python-can's LogReader, the reference."""

import can
import pytest

from dcdiag_daemon.candump import CandumpError, read_candump

LINES = """\
(1700000000.000000) vcan0 080# R
(1700000000.000020) can0 281#0011223344556677 R
(1700000000.000040) can0 181#DEADBEEF
(1700000000.000060) can0 12345678#0102 T
(1700000000.000080) can0 181#R
(1700000000.000100) can0 1ABCDEF0#R
(1700000000.000120) can0 20000040#0000000000000000
(1700000000.000140) can0 123##1AABB
"""


def test_every_kind_of_line_reads_as_logreader_reads_it(tmp_path):
    path = tmp_path / "x.log"
    path.write_text(LINES)
    ours = list(read_candump(str(path)))
    reference = [(m.timestamp, m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_remote_frame,
                  m.is_error_frame) for m in can.LogReader(str(path))]
    assert len(ours) == len(reference) == 8
    for a, b in zip(ours, reference):
        assert a[0] == pytest.approx(b[0], abs=1e-9)
        if a[5]:
            continue  # the error frame: below
        assert a[1:] == b[1:]
    # CAN_ERR_FLAG marks an error frame (linux/can.h); LogReader says so only when the bus-error
    # class bit is set too, and then drops the class.  Ours keeps it: 0x040 is bus-off.
    assert ours[6] == (pytest.approx(1700000000.00012), 0x040, bytes(8), False, False, True)


def test_a_line_that_is_no_frame_names_file_and_line(tmp_path):
    path = tmp_path / "bad.log"
    path.write_text(LINES + "this is not candump\n")
    with pytest.raises(CandumpError, match=rf"{path}:9: not a candump frame"):
        list(read_candump(str(path)))
