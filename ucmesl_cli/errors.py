"""Exceptions that the command line reports as a one-line error."""

from __future__ import annotations


class UcmeslError(Exception):
    """Base of every error caused by bad input (a path, a file, an option), not by a bug."""
