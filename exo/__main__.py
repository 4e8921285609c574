"""``python -m exo``: the same command line as ``exo``."""

import sys

from exo_cli.cli import main

sys.exit(main())
