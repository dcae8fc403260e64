"""Process exit codes, as systemd's Restart=/RestartPreventExitStatus= read them."""

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_CONFIG = 78  # EX_CONFIG from sysexits.h: bad configuration, do not restart
