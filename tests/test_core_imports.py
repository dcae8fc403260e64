"""The core imports numpy and the standard library only."""

import subprocess
import sys


def test_core_imports_neither_can_nor_rich_nor_yaml():
    code = (
        "import sys, pkgutil, importlib, dcdiag_daemon.core as core\n"
        "for m in pkgutil.iter_modules(core.__path__): importlib.import_module('dcdiag_daemon.core.' + m.name)\n"
        "print(' '.join(sorted(n for n in ('can', 'rich', 'yaml', 'cantools') if n in sys.modules)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
