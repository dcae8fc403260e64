"""The build: the per-frame path compiled by mypyc where it can be (setup.py), and said so."""

import ast
import os
import subprocess
import sys
from importlib.machinery import EXTENSION_SUFFIXES
from importlib.util import find_spec
from pathlib import Path

import pytest

import dcdiag_daemon
from dcdiag_daemon import compiled

from .test_core_purity import ERRORS, imported

PACKAGE = Path(dcdiag_daemon.__file__).parent
REPO = Path(__file__).resolve().parent.parent
LIBRARY = "dcdiag_daemon_compiled__mypyc"  # setup.py's group_name


def extensions() -> list[Path]:
    return [p for p in PACKAGE.rglob("*.so") if p.name.endswith(tuple(EXTENSION_SUFFIXES))]


@pytest.mark.skipif(os.environ.get("DCDIAG_REQUIRE_COMPILED") != "1",
                    reason="DCDIAG_REQUIRE_COMPILED=1 (.ci/run) requires the compiled per-frame path")
def test_the_per_frame_path_is_compiled_where_required():
    # a build that silently fell back to plain Python would pass every other test, slowly
    import dcdiag_daemon.core.diagnosis
    import dcdiag_daemon.pipeline

    assert compiled()
    assert dcdiag_daemon.pipeline.__file__.endswith(tuple(EXTENSION_SUFFIXES))
    assert dcdiag_daemon.core.diagnosis.__file__.endswith(tuple(EXTENSION_SUFFIXES))


def test_compiled_modules_are_no_older_than_their_source():
    # an editable install builds the extensions beside the .py files, where they shadow later edits
    if PACKAGE.resolve().parent != REPO:
        pytest.skip("an installed (not editable) package: its files are written together")
    if not extensions():
        pytest.skip("plain Python: nothing compiled")
    # each module's extension is a stub that loads the one library holding the compiled code
    library = find_spec(LIBRARY)
    assert library is not None and library.origin is not None, f"{LIBRARY} is missing: rebuild (pip install -e .)"
    built = Path(library.origin).stat().st_mtime
    stale = [str(py.relative_to(REPO)) for so in extensions()
             if (py := so.with_name(so.name.split(".")[0] + ".py")).stat().st_mtime > built]
    assert not stale, f"edited since the build; rebuild (pip install -e .) or delete the .so files: {stale}"


def test_version_says_whether_the_per_frame_path_is_compiled():
    out = subprocess.run([sys.executable, "-m", "dcdiag_daemon", "--version"], capture_output=True, text=True,
                         check=True).stdout
    expected = "per-frame path compiled" if extensions() else "per-frame path in plain Python"
    assert out.strip() == f"dcdiag-daemon {dcdiag_daemon.__version__} ({expected})"


PACKAGES = {"dcdiag_daemon.core.detectors"}
"""The compiled modules that are packages (an __init__.py)."""


def compiled_modules() -> list[str]:
    """setup.py's COMPILED, as module names (read, not run: importing setup.py would build)."""
    tree = ast.parse((REPO / "setup.py").read_text(encoding="utf-8"))
    paths = next(ast.literal_eval(node.value) for node in tree.body
                 if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "COMPILED")
    return [p.removesuffix(".py").removesuffix("/__init__").replace("/", ".") for p in paths]


def boundary_crossings(source: str, module: str, compiled: set[str]) -> list[str]:
    """What a compiled module imports that it must not: numpy (array code stays plain) or a plain
    module of the package above the core (the shell), but for the exception tree, a leaf."""
    bad = []
    for _, name in imported(source, module, package=module in PACKAGES):
        if name.split(".")[0] == "numpy":
            bad.append(name)
        elif name.startswith("dcdiag_daemon.") and not (
                name in compiled or name.startswith("dcdiag_daemon.core.") or name == ERRORS):
            bad.append(name)
    return bad


def test_compiled_modules_import_neither_numpy_nor_a_plain_shell_module():
    compiled = set(compiled_modules())
    assert {"dcdiag_daemon.pipeline", "dcdiag_daemon.codec", "dcdiag_daemon.core.criterion"} <= compiled
    crossings = {}
    for module in sorted(compiled):
        path = REPO / (module.replace(".", "/") + ("/__init__.py" if module in PACKAGES else ".py"))
        bad = boundary_crossings(path.read_text(encoding="utf-8"), module, compiled)
        if bad:
            crossings[module] = bad
    assert not crossings


def test_the_boundary_check_catches_what_it_must():
    compiled = {"dcdiag_daemon.codec", "dcdiag_daemon.core.model"}
    # the crossing issue 16 found: codec.py took ProfileError from profiles.py (which imported core.calibration)
    assert boundary_crossings("from .profiles import ProfileError\n", "dcdiag_daemon.codec", compiled) == \
        ["dcdiag_daemon.profiles"]
    assert boundary_crossings("import numpy as np\n", "dcdiag_daemon.core.model", compiled) == ["numpy"]
    assert boundary_crossings("from .profile import MotorParameters\nfrom ..errors import DataError\n",
                              "dcdiag_daemon.core.model", compiled) == []


PLAIN_BUILD = """
import importlib.machinery, sys

PARENT = sys.argv.pop(1)  # the folder holding the package


class SourceOnly:
    '''The package's .py files, never the extensions beside them: the plain-Python build of the same tree.'''

    @staticmethod
    def find_spec(name, path=None, target=None):
        if name.split(".")[0] != "dcdiag_daemon":
            return None
        for entry in path if path is not None else [PARENT]:
            spec = importlib.machinery.FileFinder(
                entry, (importlib.machinery.SourceFileLoader, importlib.machinery.SOURCE_SUFFIXES)).find_spec(name)
            if spec is not None:
                return spec
        return None


sys.meta_path.insert(0, SourceOnly)
import dcdiag_daemon.pipeline
assert dcdiag_daemon.pipeline.__file__.endswith(".py"), dcdiag_daemon.pipeline.__file__
from dcdiag_daemon.cli import main
sys.exit(main(sys.argv[1:]))
"""
"""``python -c PLAIN_BUILD PACKAGE_PARENT ARGS...``: the command line on the package's source alone."""


def test_the_compiled_and_the_plain_build_give_identical_replays(tmp_path):
    # Issue 12: the same report and, at every step, the same eq. 19 value, detector statistics and
    # estimates (the trace's full-precision floats) from the compiled extensions as from their source:
    # a fault per drive that the state estimator and the online estimates see (R, a jam, a speed gain).
    if not extensions():
        pytest.skip("plain Python: nothing compiled to compare with")
    log = tmp_path / "faults.log"
    subprocess.run([sys.executable, "-m", "dcdiag_daemon", "simulate", *(str(REPO / "drives" / f"{axis}.yaml")
                    for axis in ("x-axis", "y-axis", "z-axis")), "--duration", "6", "--seed", "21",
                    "--fault", "x-axis=resistance:x1.3@3s", "--fault", "y-axis=jam:8Nm@2s-2.5s",
                    "--fault", "z-axis=speed-sensor:gain:x1.1@3s", "--output", str(log)],
                   check=True, capture_output=True, timeout=300)
    outputs = []
    for build, command in (("compiled", [sys.executable, "-m", "dcdiag_daemon"]),
                           ("plain", [sys.executable, "-c", PLAIN_BUILD, str(PACKAGE.parent)])):
        trace = tmp_path / f"{build}.csv"
        out = subprocess.run([*command, "replay", str(log), "--profiles", str(REPO / "drives"), "--trace", str(trace)],
                             capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, f"{build}: {out.stderr}"
        outputs.append((out.stdout, trace.read_text(encoding="utf-8")))
    (compiled_report, compiled_trace), (plain_report, plain_trace) = outputs
    assert "raised" in compiled_report
    assert compiled_report == plain_report
    assert compiled_trace.count("\n") > 3 * 5000 and compiled_trace == plain_trace
