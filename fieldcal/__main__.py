from fieldcal.cli import run

run()
