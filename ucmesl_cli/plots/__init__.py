"""ucmesl_cli.plots."""
