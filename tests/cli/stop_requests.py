"""Stand-ins for ``cli.common.StopRequest``: a Ctrl-C that arrives when a test decides."""

from __future__ import annotations


class ScriptedStop:
    """A context manager like ``StopRequest`` whose ``requested`` a subclass decides."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    @property
    def requested(self) -> bool:
        raise NotImplementedError
