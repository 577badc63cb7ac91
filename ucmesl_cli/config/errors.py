"""The error every config check raises."""

from __future__ import annotations

from ucmesl_cli.errors import UcmeslError


class ConfigError(UcmeslError, ValueError):
    """A configuration value or file that cannot be used."""
