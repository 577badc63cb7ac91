"""ucmesl_cli.sim."""
