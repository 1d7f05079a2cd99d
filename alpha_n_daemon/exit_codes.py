"""Process exit codes of the `alpha-n` commands (systemd's RestartPreventExitStatus lists 2)."""

OK = 0  # `run`: every mission completed, or the daemon was asked to stop (SIGTERM/SIGINT)
FAULT = 1  # the daemon stopped because something failed (a task, a motor stop, the final
#           report write)
USAGE = 2  # config or argument error: restarting cannot help
NO_TAG = 3  # `tag read/write`: no tag within the timeout
NOT_ALPHA_N_TAG = 4  # `tag read`: a tag answered but holds no valid Alpha-N payload
NO_READER = 5  # `tag ...`: no reader answers on the SPI bus
MISSION_FAILED = 6  # `run`: the missions ran to their end, one failed and the daemon exited
#                    because they were done (a stop asked for exits 0: a service stopped
#                    by systemd is not a failed unit; the failure is in the report)
NOT_RUNNING = 7  # `status`, `submit`, `cancel`, ...: no daemon answers on the control socket
NO_ACCESS = 8  # the same commands: the control socket is there, but this user may not use it
WAIT_TIMEOUT = 9  # `submit --follow --timeout S`: the mission had not ended within S seconds
