"""Process exit codes, as systemd's Restart=/RestartPreventExitStatus= read them."""

#: Clean exit: systemd does not restart (Restart=on-failure).
EXIT_OK = 0
#: Runtime failure (bus lost, internal error): restarted by Restart=on-failure.
EXIT_FAILURE = 1
#: EX_CONFIG from sysexits.h: bad configuration. The unit's
#: RestartPreventExitStatus=78 stops a restart loop that cannot help.
EXIT_CONFIG = 78
