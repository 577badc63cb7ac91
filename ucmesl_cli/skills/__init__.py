"""ucmesl_cli.skills."""
