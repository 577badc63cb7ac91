"""Shared fixtures."""

from __future__ import annotations

import pytest

from ucmesl_cli.config import Config, load_config


@pytest.fixture(scope="session")
def smoke_cfg() -> Config:
    """The smoke preset, resolved."""
    return load_config("smoke")


@pytest.fixture(scope="session")
def paper_cfg() -> Config:
    """The paper preset, resolved."""
    return load_config("paper")
