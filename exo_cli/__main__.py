import sys

from exo_cli.cli import main

sys.exit(main())
