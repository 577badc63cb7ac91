"""The installed version of ucmesl, for every layer (the package's ``__version__``)."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("ucmesl")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"
