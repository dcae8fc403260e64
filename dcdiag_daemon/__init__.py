"""dcdiag: diagnostics of DC-motor drives by the identifiability criterion in the state space."""

__version__ = "0.1.0"
