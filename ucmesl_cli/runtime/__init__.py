"""ucmesl_cli.runtime."""
