"""The build: the per-frame path compiled by mypyc where it can be (setup.py), and said so."""

import os
import subprocess
import sys
from importlib.machinery import EXTENSION_SUFFIXES
from importlib.util import find_spec
from pathlib import Path

import pytest

import dcdiag_daemon
from dcdiag_daemon import compiled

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
