"""``python -m exo``: the same command line as ``exo``."""

from exo_cli.cli import app

app(prog_name="exo")
