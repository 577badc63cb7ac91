"""UC-MESL: uncertainty-conditioned MAP-Elites skill library for rescue robots."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("ucmesl")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
