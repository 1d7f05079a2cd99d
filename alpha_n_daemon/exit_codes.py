"""Process exit codes of the `alpha-n` commands (systemd's RestartPreventExitStatus lists 2)."""

OK = 0
FAULT = 1  # the daemon stopped because something failed
USAGE = 2  # config or argument error: restarting cannot help
NO_TAG = 3  # `tag read/write`: no tag within the timeout
NOT_ALPHA_N_TAG = 4  # `tag read`: a tag answered but holds no valid Alpha-N payload
NO_READER = 5  # `tag ...`: no reader answers on the SPI bus
MISSION_FAILED = 6  # `run`: the missions ran to their end but at least one failed
