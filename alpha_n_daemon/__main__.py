import sys

from alpha_n_daemon.cli import main

sys.exit(main())
