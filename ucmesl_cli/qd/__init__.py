"""ucmesl_cli.qd."""
