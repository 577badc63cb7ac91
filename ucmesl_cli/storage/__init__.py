"""ucmesl_cli.storage."""
