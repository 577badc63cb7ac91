"""ucmesl_cli.cli."""
