"""Processes read from Linux's /proc, for the tests that count what a killed command left."""

from __future__ import annotations

from pathlib import Path

STATE, PARENT, SESSION = 0, 1, 3
"""Fields of /proc/PID/stat counted after the command name."""


def live(field: int, value: int) -> list[int]:
    """Live (not zombie) processes whose /proc stat ``field`` equals ``value``."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[field]) == value and fields[STATE] != "Z":
            out.append(int(entry.name))
    return out


def in_session(sid: int) -> list[int]:
    """Live processes of the session ``sid``: a command started in a session of its own and
    every process it started (none of them starts one of its own)."""
    return live(SESSION, sid)

