"""Reading a YAML configuration file within bounds, with errors of one line.

A profile is a few kilobytes written by hand; whatever the path holds, the
loader answers in bounded time and memory, and with the file, the line and
the key: it refuses

- what is not a regular file (a FIFO would block the reader forever, a
  device never end), before reading a byte, and a file over ``MAX_BYTES``;
- bytes that are not UTF-8, naming the offset of the first bad one;
- nesting deeper than ``MAX_DEPTH`` (PyYAML's composer recurses: 10,000
  levels are a RecursionError), and every alias (``*name``: a few lines of
  them expand to gigabytes, the "billion laughs"); a profile needs neither;
- a key given twice in one mapping, naming both lines (PyYAML keeps the
  last one silently);
- a syntax error, as one line with its position and the key it is under
  (PyYAML's message spans several lines and ends with a caret).

The pure-Python loader is used, since the checks hook into its composer;
``MAX_BYTES`` keeps its time bounded (a fraction of a second).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

import yaml
from yaml.composer import Composer
from yaml.events import AliasEvent, MappingEndEvent, MappingStartEvent, SequenceStartEvent
from yaml.nodes import MappingNode, ScalarNode

from .errors import ProfileError

MAX_BYTES = 64 * 1024
"""A profile is 1 to 3 KiB; 20 times that is still none, and parses in about 0.2 s of CPU."""
MAX_DEPTH = 32
"""A profile nests three levels deep."""


def read_bounded(path: Path, max_bytes: int = MAX_BYTES) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes``; ProfileError otherwise.

    Opened without blocking and checked by ``fstat`` before any read, so a
    FIFO, a socket or a device is refused at once, never waited on.
    """
    source = str(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | os.O_NOCTTY)
    except OSError as err:
        raise ProfileError(source, "", f"cannot read: {err.strerror}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise ProfileError(source, "", f"cannot read: not a regular file but {file_kind(mode)}")
        chunks, size = [], 0
        while size <= max_bytes:
            chunk = os.read(fd, max_bytes + 1 - size)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as err:
        raise ProfileError(source, "", f"cannot read: {err.strerror}") from None
    finally:
        os.close(fd)
    if size > max_bytes:
        raise ProfileError(source, "", f"larger than {max_bytes // 1024} KiB: that is no profile")
    return b"".join(chunks)


def file_kind(mode: int) -> str:
    """"a FIFO", "a folder", ... of a ``st_mode`` that is not a regular file's."""
    for test, kind in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device")):
        if test(mode):
            return kind
    return "a special file"


def decode_utf8(data: bytes, source: str) -> str:
    """``data`` as text; ProfileError naming the first byte that is not UTF-8, its offset and line."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        line = data.count(b"\n", 0, err.start) + 1
        raise ProfileError(f"{source}:{line}", "", f"not UTF-8: byte {data[err.start]:#04x} at offset "
                           f"{err.start}") from None


class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader whose composer refuses aliases, deep nesting and duplicate keys, and knows the key path."""

    def __init__(self, stream: str, source: str, max_depth: int):
        super().__init__(stream)
        self.source, self.max_depth = source, max_depth
        self.depth = 0
        self.key_path: list[str] = []  # the keys above the node being composed

    def refuse(self, mark: Any, message: str) -> ProfileError:
        return ProfileError(f"{self.source}:{mark.line + 1}", ".".join(self.key_path), message)

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(AliasEvent):
            event = self.peek_event()
            raise self.refuse(event.start_mark, f"alias *{event.anchor}: aliases are not allowed in a "
                              "profile; write the value out")
        nested = self.check_event(MappingStartEvent, SequenceStartEvent)
        if nested:
            self.depth += 1
            if self.depth > self.max_depth:
                raise self.refuse(self.peek_event().start_mark, f"nested deeper than {self.max_depth} levels")
        node = Composer.compose_node(self, parent, index)
        if nested:
            self.depth -= 1
        return node

    def compose_mapping_node(self, anchor: Any) -> MappingNode:
        start = self.get_event()
        tag = start.tag
        if tag is None or tag == "!":
            tag = self.resolve(MappingNode, None, start.implicit)
        node = MappingNode(tag, [], start.start_mark, None, flow_style=start.flow_style)
        if anchor is not None:
            self.anchors[anchor] = node
        lines: dict[str, int] = {}
        while not self.check_event(MappingEndEvent):
            key = self.compose_node(node, None)
            name = key.value if isinstance(key, ScalarNode) else "?"
            line = key.start_mark.line + 1
            if isinstance(key, ScalarNode):
                if name in lines:
                    self.key_path.append(name)
                    raise self.refuse(key.start_mark, f"given twice, at lines {lines[name]} and {line}; "
                                      "keep one")
                lines[name] = line
            self.key_path.append(name)
            value = self.compose_node(node, key)
            self.key_path.pop()
            node.value.append((key, value))
        node.end_mark = self.get_event().end_mark
        return node


def parse_yaml(text: str, source: str, max_depth: int = MAX_DEPTH) -> Any:
    """The one document in ``text``; ProfileError of one line: file, line, key and what is wrong."""
    try:
        loader = _BoundedLoader(text, source, max_depth)
    except yaml.reader.ReaderError as err:  # the reader checks every character first
        line = text.count("\n", 0, err.position) + 1
        raise ProfileError(f"{source}:{line}", "", f"not valid YAML: character {err.character:#06x} at "
                           f"offset {err.position}: {err.reason}") from None
    try:
        return loader.get_single_data()
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        problem = err.problem or err.context or "not valid YAML"
        context = f" ({err.context})" if err.context and err.problem else ""
        where = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark else source
        raise ProfileError(where, ".".join(loader.key_path), f"not valid YAML: {problem}{context}") from None
    except ProfileError:  # the composer's own refusals, already one line
        raise
    except ValueError as err:  # a scalar of an implicit type that is none: a timestamp on 30 February
        raise ProfileError(source, ".".join(loader.key_path), f"not valid YAML: {err}") from None
    finally:
        loader.dispose()


def load_yaml(path: str | Path, max_bytes: int = MAX_BYTES, max_depth: int = MAX_DEPTH) -> Any:
    """The YAML document of the file ``path``, read within the bounds above."""
    path = Path(path)
    return parse_yaml(decode_utf8(read_bounded(path, max_bytes), str(path)), str(path), max_depth)
