"""Suite-wide set-up: quiet logs (warnings and worse, on stderr) unless a test configures its own."""

from __future__ import annotations

import sys

from alpha_n_daemon.runtime.logging import configure_logging
from alpha_n_daemon.tasks.executor import MissionContext

configure_logging("console", MissionContext(), "warning", stream=sys.stderr)
