"""Editing a profile file in place: one key's value, with a comment, the rest byte for byte.

``calibrate --write`` writes gamma this way and ``identify --write`` the
motor's parameters: the file keeps its comments, its layout and its units
elsewhere, and is read back to check that only the intended values moved.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from pathlib import Path

from .core.profile import DriveProfile
from .errors import DcdiagError, ProfileError
from .profiles import load_profile


def rewrite_value(text: str, section: str, key: str, value: str, comment: Sequence[str],
                  markers: tuple[str, ...]) -> str:
    """``text`` with the value of ``section.key`` replaced by ``value`` and ``comment`` above it.

    The key's line in the block-style top-level mapping ``section:`` is
    edited in place (its inline comment kept, in its column where the new
    value leaves room); a comment block right above it that starts with one
    of ``markers`` is replaced, any other is kept and the new comment goes
    below it.  Everything else stays byte for byte.
    """
    lines = text.splitlines(keepends=True)
    head = re.compile(rf"^{re.escape(section)}:[ \t]*(#.*)?$")
    start = next((i for i, line in enumerate(lines) if head.match(line.rstrip("\r\n"))), None)
    if start is None:
        raise ValueError(f"no block-style '{section}:' line at the top level to edit")
    key_at = None
    for i in range(start + 1, len(lines)):
        bare = lines[i].rstrip("\r\n")
        if bare and not bare[0].isspace() and not bare.startswith("#"):
            break  # the next top-level key
        if re.match(rf"^[ \t]+{re.escape(key)}:", bare):
            key_at = i
            break
    if key_at is None:
        raise ValueError(f"no '{key}:' line in the {section} block to edit")
    line = lines[key_at]
    ending = line[len(line.rstrip("\r\n")):]
    match = re.match(rf"^(?P<head>[ \t]+{re.escape(key)}:[ \t]*)(?P<value>[^#]*?)(?P<tail>[ \t]+#.*)?$",
                     line.rstrip("\r\n"))
    if match is None or not match.group("value"):
        raise ValueError(f"cannot read the {key} line {line.strip()!r}")
    indent = re.match(r"^[ \t]+", line).group(0)
    new_line = f"{match.group('head')}{value}"
    tail = match.group("tail")
    if tail:
        column = len(line.rstrip("\r\n")) - len(tail.lstrip())
        new_line += " " * max(1, column - len(new_line)) + tail.lstrip()
    new_line += ending
    first = key_at
    while first - 1 > start and lines[first - 1].strip().startswith("#") and lines[first - 1].startswith(indent):
        first -= 1
    block = [ln.strip() for ln in lines[first:key_at]]
    if not (block and block[0].startswith(markers)):
        first = key_at  # not ours: keep it
    new_comment = [f"{indent}{c}{ending or chr(10)}" for c in comment]
    return "".join(lines[:first] + new_comment + [new_line] + lines[key_at + 1:])


def write_checked(path: str | Path, edit: Callable[[str], str], expected: Callable[[DriveProfile], DriveProfile],
                  what: str) -> None:
    """Write ``edit(text)`` into the profile and check it reads back as ``expected(old profile)``.

    On any failure the file is left as it was and a DcdiagError says so.
    """
    path = Path(path)
    before = path.read_text(encoding="utf-8")
    old = load_profile(path)
    try:
        after = edit(before)
    except ValueError as err:
        raise DcdiagError(f"{path}: writing {what} failed, file left as it was: {err}") from None
    path.write_text(after, encoding="utf-8")
    try:
        if load_profile(path) != expected(old):
            raise ValueError(f"the profile read back differs in more than {what}")
    except (ProfileError, ValueError) as err:
        path.write_text(before, encoding="utf-8")
        raise DcdiagError(f"{path}: writing {what} failed, file left as it was: {err}") from None
