from exo_cli.cli import app

app()
