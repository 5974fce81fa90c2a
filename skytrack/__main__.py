from skytrack.cli import app

app()
