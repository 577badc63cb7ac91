"""ucmesl_cli.estimation."""
