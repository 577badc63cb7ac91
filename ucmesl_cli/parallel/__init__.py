"""ucmesl_cli.parallel."""
