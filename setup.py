"""The build: the per-frame path compiled with mypyc where a C compiler allows.

Every frame a gateway receives runs through the modules of ``COMPILED``; they
are ordinary type-checked Python, and mypyc turns them into C extensions
that run the same source about three times faster (docs/benchmarks.md).
The .py files ship beside the extensions, and Python prefers an extension
to a .py of the same name.  Without a C compiler, or with
``DCDIAG_PURE_PYTHON=1`` (while editing those modules: an editable install
puts the extensions next to the .py files and they would shadow the edits;
this removes them), the package installs as plain Python and behaves the
same, only slower.
"""

import glob
import os
import sys

from setuptools import setup
from setuptools.command.build_ext import build_ext

COMPILED = [
    "dcdiag_daemon/pipeline.py",
    "dcdiag_daemon/codec.py",
    "dcdiag_daemon/freeze/capture.py",
    "dcdiag_daemon/freeze/state.py",
    "dcdiag_daemon/core/assembly.py",
    "dcdiag_daemon/core/criterion.py",
    "dcdiag_daemon/core/decision.py",
    "dcdiag_daemon/core/diagnosis.py",
    "dcdiag_daemon/core/estimator.py",
    "dcdiag_daemon/core/model.py",
    "dcdiag_daemon/core/regression.py",
    "dcdiag_daemon/core/sample.py",
    "dcdiag_daemon/core/detectors/__init__.py",
    "dcdiag_daemon/core/detectors/consistency.py",
    "dcdiag_daemon/core/detectors/identifiability.py",
    "dcdiag_daemon/core/detectors/limits.py",
    "dcdiag_daemon/core/detectors/residual.py",
    "dcdiag_daemon/core/detectors/parameters.py",
    "dcdiag_daemon/core/parameters.py",
    "dcdiag_daemon/core/isolation.py",
]


class OptionalBuildExt(build_ext):
    """Build the extensions if this machine can; otherwise say so and install the plain Python."""

    def finalize_options(self):
        super().finalize_options()
        self.force = True  # always link anew: tests/test_build.py dates the build by the library's mtime

    def run(self):
        package = os.path.dirname(self.get_ext_fullpath("dcdiag_daemon.pipeline"))
        remove_extensions(package, keep={self.get_ext_fullpath(ext.name) for ext in self.extensions})
        try:
            super().run()
        except Exception as err:  # no compiler, no Python headers: setuptools raises several kinds
            # all or nothing: a module's extension without the shared library they all load fails to import
            remove_extensions(package)
            print(f"dcdiag-daemon: not compiling the per-frame path ({err}); installing it as plain Python",
                  file=sys.stderr)


def remove_extensions(package: str, keep: set[str] = frozenset()) -> None:
    """Delete the extension files under ``package`` but ``keep``.

    One left from an earlier build (in build/, or beside the .py files of an
    editable install) would shadow its .py file, or load a library that no
    longer holds its module.
    """
    kept = {os.path.abspath(path) for path in keep}
    for pattern in ("*.so", "*.pyd"):
        for path in glob.glob(os.path.join(package, "**", pattern), recursive=True):
            if os.path.abspath(path) not in kept:
                os.remove(path)


def extensions():
    if os.environ.get("DCDIAG_PURE_PYTHON") == "1":
        for package in ["dcdiag_daemon", *glob.glob(os.path.join("build", "lib*", "dcdiag_daemon"))]:
            remove_extensions(package)
        return []
    from mypyc.build import mypycify

    return mypycify(COMPILED, opt_level="3", group_name="dcdiag_daemon_compiled")


setup(ext_modules=extensions(), cmdclass={"build_ext": OptionalBuildExt})
