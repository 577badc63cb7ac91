"""ucmesl_cli.selectors."""
