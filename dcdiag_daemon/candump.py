"""Reading and writing candump ``.log`` files: the format replay meets most, at millions of lines.

python-can's ``LogReader`` builds a ``can.Message`` per line, which costs more
than judging the frame; this reader yields plain tuples.  It reads the lines
``candump -L`` and python-can's writer produce,

    (1700000000.000020) can0 281#0011223344556677 R
    (1700000000.000040) can0 12345678#R             (29-bit id, remote)
    (1700000000.000060) can0 20000040#0000000000000000   (error frame: CAN_ERR_FLAG)
    (1700000000.000080) can0 123##1AABB             (CAN FD: flags nibble, then data)

and is tested against ``LogReader`` as the reference, with one difference on
purpose: a line whose id carries CAN_ERR_FLAG is an error frame, as
linux/can.h defines it, with its error classes kept in the id (LogReader
calls it an error frame only with the bus-error class set, and drops the
classes).
"""

from __future__ import annotations

from collections.abc import Iterator

from .errors import DataError

CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF

Frame = tuple[float, int, bytes, bool, bool, bool]  # timestamp, id, data, extended, remote, error


class CandumpError(DataError, ValueError):
    """A line that is not a candump frame: the file and the line number say where."""


def read_candump(path: str) -> Iterator[Frame]:
    fromhex = bytes.fromhex
    with open(path, encoding="ascii", errors="replace") as f:
        for number, line in enumerate(f, 1):
            try:
                stamp, _channel, frame = line.split()[:3]
                ident, _, data = frame.partition("#")
                can_id = int(ident, 16)
                timestamp = float(stamp[1:-1])
                if data[:1] == "#":  # CAN FD
                    payload, remote = fromhex(data[2:]), False
                elif data[:1] in ("R", "r"):
                    payload, remote = b"", True
                else:
                    payload, remote = fromhex(data), False
            except ValueError:
                if not line.strip():
                    continue
                raise CandumpError(f"{path}:{number}: not a candump frame: {line.strip()!r}") from None
            if can_id & CAN_ERR_FLAG:
                yield timestamp, can_id & CAN_EFF_MASK, payload, False, False, True
            else:
                yield timestamp, can_id, payload, len(ident) > 3, remote, False


def candump_line(timestamp: float, can_id: int, data: bytes | bytearray, is_extended: bool, is_remote: bool,
                 channel: str) -> str:
    """One frame as ``candump -L`` prints it (and python-can's writer writes it), with its newline."""
    ident = f"{can_id:08X}" if is_extended else f"{can_id:03X}"
    payload = "R" if is_remote else data.hex().upper()
    return f"({timestamp:.6f}) {channel} {ident}#{payload}\n"
