"""The subcommands of ``dcdiag-daemon``: one module each, with ``add_subparser``."""
