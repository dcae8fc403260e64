"""dcdiag: diagnostics of DC-motor drives by the identifiability criterion in the state space."""

__version__ = "0.1.0"


def compiled() -> bool:
    """Whether the per-frame path runs compiled by mypyc (setup.py) or as plain Python."""
    from importlib.machinery import EXTENSION_SUFFIXES
    from importlib.util import find_spec

    spec = find_spec(f"{__name__}.pipeline")  # found, not imported: --version stays quick
    return spec is not None and spec.origin is not None and spec.origin.endswith(tuple(EXTENSION_SUFFIXES))
