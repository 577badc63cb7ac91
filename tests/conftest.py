"""Shared fixtures."""

from __future__ import annotations

from ucmesl_cli.machine import pin_kernels

pin_kernels()  # as the ``ucmesl`` command does, before anything loads numpy

import pytest  # noqa: E402

from ucmesl_cli.config import Config, load_config  # noqa: E402


@pytest.fixture(scope="session")
def smoke_cfg() -> Config:
    """The smoke preset, resolved."""
    return load_config("smoke")


@pytest.fixture(scope="session")
def paper_cfg() -> Config:
    """The paper preset, resolved."""
    return load_config("paper")
