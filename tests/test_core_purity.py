"""The core is only the core: every module under core/ is read, and each may import only
the standard library's computing modules, numpy and other core modules.

The allowed list is short on purpose: a module that is not on it (os, time, io,
socket, subprocess, threading, logging, can, yaml, rich, a shell module of
dcdiag_daemon, ...) fails the test, and so does a call that reads or writes a
file, prints, or reads a clock, written without an import (``open``, ``print``,
``np.load``).
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import dcdiag_daemon.core

CORE = Path(dcdiag_daemon.core.__file__).parent
CORE_MODULES = sorted(CORE.rglob("*.py"))

ALLOWED = {
    "__future__", "abc", "bisect", "collections", "collections.abc", "dataclasses", "enum", "fractions",
    "functools", "heapq", "itertools", "math", "numbers", "operator", "re", "statistics", "typing",
    "numpy",
}
"""Computing, never touching the world: no file, clock, process, thread, socket or terminal."""
ERRORS = "dcdiag_daemon.errors"
"""The exception tree: above the core in the package, beneath everything in fact (it imports nothing)."""
FORBIDDEN_CALLS = {"open", "print", "input", "breakpoint", "exec", "eval", "__import__"}
FORBIDDEN_NUMPY = {"load", "save", "savez", "savez_compressed", "loadtxt", "savetxt", "genfromtxt", "fromfile",
                   "tofile", "memmap", "datetime64"}
"""numpy's own file I/O and clock."""


def module_name(path: Path) -> str:
    parts = path.relative_to(CORE.parent.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(source: str, module: str, package: bool = False) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``source`` of ``module``, relative ones resolved."""
    here = module.split(".") if package else module.split(".")[:-1]
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level:
            out.append((node.lineno, node.module))
        elif isinstance(node, ast.ImportFrom):
            base = ".".join(here[:len(here) - node.level + 1] + ([node.module] if node.module else []))
            # `from . import x` may name a module
            out += [(node.lineno, base)] if node.module else [(node.lineno, f"{base}.{a.name}") for a in node.names]
    return out


def imports_of(path: Path) -> list[tuple[int, str]]:
    return imported(path.read_text(encoding="utf-8"), module_name(path), path.name == "__init__.py")


def io_calls(source: str) -> list[str]:
    """The calls of ``source`` that read or write a file or the terminal without an import."""
    bad = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id in FORBIDDEN_CALLS:
                bad.append(f"line {node.lineno}: {f.id}()")
            elif (isinstance(f, ast.Attribute) and f.attr in FORBIDDEN_NUMPY and isinstance(f.value, ast.Name)
                  and f.value.id in ("np", "numpy")):
                bad.append(f"line {node.lineno}: np.{f.attr}()")
    return bad


def allowed(name: str) -> bool:
    if name == "dcdiag_daemon.core" or name.startswith("dcdiag_daemon.core.") or name == ERRORS:
        return True
    return name in ALLOWED or name.split(".")[0] == "numpy"


def test_the_test_reads_every_core_module():
    names = {module_name(p) for p in CORE_MODULES}
    # the four the old test named, the detectors' package and this split's modules among them
    assert {"dcdiag_daemon.core.model", "dcdiag_daemon.core.criterion", "dcdiag_daemon.core.decision",
            "dcdiag_daemon.core.simulator", "dcdiag_daemon.core.detectors.consistency",
            "dcdiag_daemon.core.judging"} <= names
    assert len(names) == len(CORE_MODULES) >= 20


@pytest.mark.parametrize("path", CORE_MODULES, ids=lambda p: str(p.relative_to(CORE)))
def test_a_core_module_imports_only_computing_modules_and_the_core(path):
    bad = [f"line {line}: {name}" for line, name in imports_of(path) if not allowed(name)]
    assert not bad, f"{path.relative_to(CORE.parent)} imports outside the core: {bad}"


@pytest.mark.parametrize("path", CORE_MODULES, ids=lambda p: str(p.relative_to(CORE)))
def test_a_core_module_calls_no_io_builtin(path):
    bad = io_calls(path.read_text(encoding="utf-8"))
    assert not bad, f"{path.relative_to(CORE.parent)} does I/O: {bad}"


@pytest.mark.parametrize("module, source, expected", [
    ("dcdiag_daemon.core.probe", "import os.path\n", ["os.path"]),
    ("dcdiag_daemon.core.probe", "from time import monotonic\n", ["time"]),
    ("dcdiag_daemon.core.probe", "import datetime, can\n", ["datetime", "can"]),
    ("dcdiag_daemon.core.probe", "from ..profiles import load_profile\n", ["dcdiag_daemon.profiles"]),
    ("dcdiag_daemon.core.probe", "from .. import compiled\n", ["dcdiag_daemon.compiled"]),
    ("dcdiag_daemon.core.detectors.probe", "from ...bus import open_bus\n", ["dcdiag_daemon.bus"]),
    ("dcdiag_daemon.core.detectors.probe", "from ..decision import Judgement\nfrom . import Detector\n", []),
    ("dcdiag_daemon.core.probe", "def f():\n    import subprocess\n", ["subprocess"]),
])
def test_the_import_check_catches_what_it_must(module, source, expected):
    assert [name for _, name in imported(source, module) if not allowed(name)] == expected


def test_the_io_check_catches_what_it_must():
    source = "def f(x):\n    print(x)\n    return np.loadtxt(open('a'))\n"
    assert io_calls(source) == ["line 2: print()", "line 3: np.loadtxt()", "line 3: open()"]


def test_importing_the_whole_core_loads_nothing_above_it():
    code = (
        "import sys, pkgutil, importlib, dcdiag_daemon.core as core\n"
        "for m in pkgutil.walk_packages(core.__path__, 'dcdiag_daemon.core.'): importlib.import_module(m.name)\n"
        "print(' '.join(sorted(n for n in sys.modules if n.split('.')[0] in ('can', 'rich', 'yaml', 'cantools')\n"
        f"    or (n.startswith('dcdiag_daemon.') and not n.startswith('dcdiag_daemon.core') and n != {ERRORS!r}))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_the_exception_tree_the_core_may_raise_imports_nothing():
    path = CORE.parent / "errors.py"
    assert [name for _, name in imported(path.read_text(encoding="utf-8"), ERRORS)] == ["__future__"]
