"""ucmesl_cli.mission."""
