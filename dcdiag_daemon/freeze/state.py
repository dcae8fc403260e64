"""A drive's judging state as plain JSON values, and back: the header that lets a freeze file replay exactly.

Some detectors remember far more than a freeze file's seconds of frames: the
parameter-change detectors compare a fast fit with the slow fit's level of
3 s of *excited* motion earlier, a slow recursive fit forgets only
exponentially, and a cruise between two moves may last any time.  No
bounded "before" part replays such a memory; a copy of the state does.  So
the capture takes, now and then, a checkpoint of each drive (``capture``: the
drive's step assembler and diagnosis, every detector, estimate and debouncer
in it; kept ``packed``), a freeze file's frames begin right after the
checkpoint it chose, and the checkpoint is written beside the file as its
state header (``unpacked`` and made JSON on the writer thread); ``replay``
loads it into its new drive (``restore``) before the first frame, and from
there judges exactly as the daemon did.

Generic on purpose: what a detector keeps is found by walking its attributes
(``vars`` in plain Python, ``__mypyc_attrs__`` compiled), so a new detector,
estimate or isolation table needs no code here.  What is captured:

* numbers, strings, booleans, None; lists, deques, tuples, sets, dicts,
  enums of the package; objects of classes of the package, attribute by attribute.
  The same object or list reached twice is written once and referred to
  (``{"ref": n}``): the resistance and flux detectors share one estimate.
* Not captured: frozen dataclasses, named tuples and frozensets, which are
  configuration from the profile (``DriveProfile``, a frame's ``Part``), the
  same in the replay's drive, which is built from the same profile.

Anything else (a callable, bytes, a class from outside the package) is a
``TypeError`` naming where it was found: a checkpoint is not taken rather than
taken wrong.  ``restore`` writes into the replay's objects in place (the
pipeline holds references to them); an object it cannot write into (a slot
that held None, an object shared differently, a module's constant) is built
anew through its constructor, whose parameters are its attributes' names.
Loading builds only classes of this package and calls no other code.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import importlib
import inspect
import marshal
import sys
from collections import deque
from collections.abc import Iterable
from typing import Any, Final

from ..errors import DataError

PACKAGE = "dcdiag_daemon"
_PLAIN = frozenset((bool, int, float, str))


class StateMismatch(DataError, ValueError):
    """A state header that does not fit the objects it is restored into, or names what it may not."""


def profile_fingerprint(profile: object) -> str:
    """A digest of a profile, every field: a state applies only to a drive of the very same profile."""
    return hashlib.sha256(repr(profile).encode("utf-8")).hexdigest()[:16]


NOT_PLAIN: Final = 0  # what ``plain_items`` says of items: some is none of the below
PLAIN_ITEMS: Final = 1  # every one None or exactly a float, int, bool or str
FLOAT_ITEMS: Final = 2  # every one exactly a float, and there is one at least


def plain_items(values: Iterable[object]) -> int:
    """What ``values`` holds: ``NOT_PLAIN``, ``PLAIN_ITEMS`` or ``FLOAT_ITEMS``; a ring of floats, most often,
    which a checkpoint keeps as it is.  Compiled (setup.py), since a checkpoint asks it of
    every list of every drive every second: the measuring-system check's five rings of 10,000 floats took
    2.1 of a checkpoint's 2.2 ms as ``frozenset.issuperset(map(type, ring))`` (0.05 ms a ring compiled)."""
    floats = True
    empty = True
    for value in values:
        empty = False
        kind = type(value)
        if kind is float:
            continue
        floats = False
        if kind is not int and kind is not bool and kind is not str and value is not None:
            return NOT_PLAIN
    return FLOAT_ITEMS if floats and not empty else PLAIN_ITEMS


def capture(root: object) -> Any:
    """``root`` and everything it holds, as JSON values (see the module's docstring)."""
    return _Capture().value(root, "drive")


def packed(root: object) -> tuple[bytes, list[list[float]]]:
    """``capture(root)`` as a few objects: what a checkpoint keeps on the daemon loop (freeze/capture.py).

    A checkpoint is kept for seconds, eight drives' four at a time; as ``capture``'s thousand or so dicts
    and lists each, kept alive, the interpreter's garbage collector walked them over and over, which cost
    the loop about as much as taking them.  Packed, they are one bytes object (``marshal``, format 2: no
    back-references, whose table costs more than they save here), but for the lists of floats (the
    rings), kept beside it as copies: packing their floats costs more than walking a list does.
    ``unpacked`` gives the very values ``capture`` gave, on the writer thread, which writes them as JSON.
    """
    walk = _Capture(floats=[])
    tree = walk.value(root, "drive")
    assert walk.floats is not None
    return marshal.dumps(tree, 2), walk.floats


def unpacked(state: tuple[bytes, list[list[float]]]) -> Any:
    """What ``packed`` packed: ``capture``'s values."""
    data, floats = state
    return _unpack_floats(marshal.loads(data), floats)


def _unpack_floats(value: Any, floats: list[list[float]]) -> Any:
    items = value.items() if type(value) is dict else enumerate(value) if type(value) is list else ()
    for key, item in items:
        if type(item) is bytes:  # a list of floats's place: nothing else of capture's values is bytes
            value[key] = floats[int(item)]
        elif type(item) is dict or type(item) is list:
            _unpack_floats(item, floats)
    return value


def restore(root: object, state: Any) -> None:
    """Write ``state`` (from ``capture``) into ``root``, an object of the same class made from the same profile."""
    restored = _Restore().into(root, state, "drive")
    if restored is not root:
        kind = state.get("object") if isinstance(state, dict) else type(state).__qualname__
        raise StateMismatch(f"drive: the state is of {kind}, not of {type(root).__qualname__}")


def _is_configuration(cls: type) -> bool:
    """Whether objects of ``cls`` are immutable values from the profile: the replay's drive has the same ones."""
    if issubclass(cls, frozenset) or (issubclass(cls, tuple) and cls is not tuple):
        return True
    params = getattr(cls, "__dataclass_params__", None)
    return params is not None and params.frozen


def _package_object(cls: type) -> tuple[str, list[str] | None] | None:
    """A class of the package whose objects are kept attribute by attribute: its name and, compiled, its
    attributes' names (a plain-Python object's are its own: ``vars``); None for a class from elsewhere."""
    if not cls.__module__.startswith(PACKAGE + ".") or issubclass(cls, type):
        return None
    names = getattr(cls, "__mypyc_attrs__", None)
    return f"{cls.__module__}:{cls.__qualname__}", None if names is None else _own(names)


def _own(names: Iterable[str]) -> list[str]:
    return [n for n in names if not n.startswith("__")]


# What depends on an object's class only, looked up once per class: a checkpoint of every drive
# every second walks the same few classes over and over.
_CONFIGURATION: dict[type, bool] = {}
_PACKAGE_OBJECTS: dict[type, tuple[str, list[str] | None] | None] = {}


class _Capture:
    def __init__(self, floats: list[list[float]] | None = None) -> None:
        self.floats = floats  # packing (``packed``): the lists of floats, each in its place as its index
        self.seen: dict[int, int] = {}  # id of an object or list -> its number
        self.keep: list[object] = []  # what was numbered, alive until the capture ends: ids stay unique

    def _number(self, value: object) -> int:
        n = len(self.keep)
        self.seen[id(value)] = n
        self.keep.append(value)
        return n

    def value(self, value: object, where: str) -> Any:
        cls = type(value)
        if value is None or cls in _PLAIN:
            return value
        if id(value) in self.seen:
            return {"ref": self.seen[id(value)]}
        # the containers of exact types first: neither enums nor plain values, and most of what is walked
        if type(value) is list:
            n = self._number(value)
            return {"#": n, "list": self._items(value, where)}
        if type(value) is deque:
            n = self._number(value)
            return {"#": n, "deque": self._items(value, where), "maxlen": value.maxlen}
        if type(value) is tuple:
            return {"tuple": [self.value(v, f"{where}[{i}]") for i, v in enumerate(value)]}
        if isinstance(value, enum.Enum):
            return {"enum": _class_name(value), "name": value.name}
        if isinstance(value, (bool, int, float, str)):
            return _plain(value)
        if isinstance(value, set):
            return {"set": [self.value(v, f"{where} item") for v in value]}
        if isinstance(value, dict):
            n = self._number(value)
            return {"#": n, "dict": [[self.value(k, f"{where} key"), self.value(v, f"{where}[{k!r}]")]
                                     for k, v in value.items()]}
        try:
            kept = _PACKAGE_OBJECTS[cls]
        except KeyError:
            kept = _PACKAGE_OBJECTS[cls] = _package_object(cls)
        if kept is None or callable(value):
            raise TypeError(f"{where}: a {cls.__module__}.{cls.__qualname__} cannot be kept in a freeze file's "
                            f"state header (expected numbers, strings, containers or objects of {PACKAGE})")
        name, names = kept
        n = self._number(value)
        attrs = {}
        configuration = _CONFIGURATION
        for attribute in names if names is not None else _own(vars(value)):
            try:
                item = getattr(value, attribute)
            except AttributeError:  # declared, never set
                continue
            kind = type(item)
            if item is None or kind in _PLAIN:
                attrs[attribute] = item
                continue
            try:
                skip = configuration[kind]
            except KeyError:
                skip = configuration[kind] = _is_configuration(kind)
            if not skip:
                attrs[attribute] = self.value(item, f"{where}.{attribute}")
        return {"#": n, "object": name, "attrs": attrs}

    def _items(self, values: list | deque, where: str) -> list | bytes:
        plain = plain_items(values)
        if plain == FLOAT_ITEMS and self.floats is not None:  # a ring of floats, most often
            self.floats.append(list(values))
            return b"%d" % (len(self.floats) - 1)
        if plain:  # as it is
            return list(values)
        return [self.value(v, f"{where}[{i}]") for i, v in enumerate(values)]


def _plain(value: object) -> Any:
    """A subclass of a plain type (a Counter's int, say) as the plain type."""
    for kind in (bool, int, float, str):
        if isinstance(value, kind):
            return kind(value)
    raise AssertionError(value)


def _class_name(value: object) -> str:
    cls = type(value)
    return f"{cls.__module__}:{cls.__qualname__}"


def _package_class(name: str, where: str) -> type:
    """The class ``module:Qualname`` of this package; nothing else is ever loaded."""
    module, _, qualname = name.partition(":")
    if not module.startswith(PACKAGE + ".") or not qualname:
        raise StateMismatch(f"{where}: {name!r} is not a class of {PACKAGE}")
    found: object = importlib.import_module(module)
    for part in qualname.split("."):
        found = getattr(found, part, None)
    if not isinstance(found, type) or found.__module__ != module:
        raise StateMismatch(f"{where}: {name!r} is not a class of {PACKAGE}")
    return found


def _module_constants() -> set[int]:
    """The ids of the package's module-level objects: shared by every drive, never written into."""
    ids: set[int] = set()
    for name, module in list(sys.modules.items()):
        if name.startswith(PACKAGE + ".") and module is not None:
            ids.update(id(v) for v in vars(module).values())
    return ids


class _Restore:
    def __init__(self) -> None:
        self.made: dict[int, object] = {}  # number -> the object or list restored under it
        self.used: set[int] = set()  # ids of the objects written into: each at most once
        self.constants = _module_constants()

    def _writable(self, existing: object) -> bool:
        return id(existing) not in self.used and id(existing) not in self.constants

    def into(self, existing: object, state: Any, where: str) -> Any:
        """The value ``state`` describes, written into ``existing`` where it can be."""
        if not isinstance(state, dict):
            return state
        if "ref" in state:
            if state["ref"] not in self.made:
                raise StateMismatch(f"{where}: a reference to #{state['ref']}, not written before it")
            return self.made[state["ref"]]
        if "enum" in state:
            cls = _package_class(state["enum"], where)
            if not issubclass(cls, enum.Enum):
                raise StateMismatch(f"{where}: {state['enum']!r} is not an enumeration")
            return cls[state["name"]]
        if "tuple" in state:  # its objects written into those of the tuple it replaces, where it has them
            items = state["tuple"]
            olds = existing if type(existing) is tuple and len(existing) == len(items) else (None,) * len(items)
            return tuple(self.into(old, v, f"{where}[{i}]") for i, (old, v) in enumerate(zip(olds, items)))
        if "set" in state:
            return {self.into(None, v, f"{where} item") for v in state["set"]}
        if "list" in state:
            return self._list(existing, state, where)
        if "deque" in state:
            return self._deque(existing, state, where)
        if "dict" in state:
            return self._dict(existing, state, where)
        if "object" in state:
            return self._object(existing, state, where)
        raise StateMismatch(f"{where}: {sorted(state)} is no value of a state header")

    def _list(self, existing: object, state: dict, where: str) -> list:
        items = state["list"]
        olds = existing if type(existing) is list and len(existing) == len(items) else [None] * len(items)
        values = [self.into(old, v, f"{where}[{i}]") for i, (old, v) in enumerate(zip(olds, items))]
        if type(existing) is list and self._writable(existing):
            self.used.add(id(existing))
            existing[:] = values
            out = existing
        else:
            out = values
        self.made[state["#"]] = out
        return out

    def _deque(self, existing: object, state: dict, where: str) -> deque:
        items = [self.into(None, v, f"{where}[{i}]") for i, v in enumerate(state["deque"])]
        if type(existing) is deque and existing.maxlen == state["maxlen"] and self._writable(existing):
            out = existing
            out.clear()
            out.extend(items)
        else:
            out = deque(items, state["maxlen"])
        self.used.add(id(out))
        self.made[state["#"]] = out
        return out

    def _dict(self, existing: object, state: dict, where: str) -> dict:
        pairs = [(self.into(None, k, f"{where} key"), v) for k, v in state["dict"]]
        old = existing if isinstance(existing, dict) else {}
        values = {k: self.into(old.get(k), v, f"{where}[{k!r}]") for k, v in pairs}
        out: dict = existing if isinstance(existing, dict) and self._writable(existing) else {}
        self.used.add(id(out))
        out.clear()
        out.update(values)
        self.made[state["#"]] = out
        return out

    def _object(self, existing: object, state: dict, where: str) -> object:
        cls = _package_class(state["object"], where)
        attrs: dict = state["attrs"]
        if type(existing) is cls and self._writable(existing):
            obj = existing
            self.used.add(id(obj))
            self.made[state["#"]] = obj
            for name, value in attrs.items():
                setattr(obj, name, self.into(getattr(obj, name, None), value, f"{where}.{name}"))
            return obj
        values = {name: self.into(None, value, f"{where}.{name}") for name, value in attrs.items()}
        try:
            params = inspect.signature(cls).parameters
            obj = cls(**{p: values[p] for p in params if p in values})
        except (TypeError, ValueError) as err:
            raise StateMismatch(f"{where}: a new {cls.__qualname__} cannot be made from its attributes "
                                f"({err})") from None
        for name, value in values.items():
            setattr(obj, name, value)
        self.made[state["#"]] = obj
        self.used.add(id(obj))
        return obj
