"""How the work is spread over the machine; never a paper value, never changes a result."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class ComputeConfig:
    """How the work is spread over this machine (not a paper value)."""

    batch: int = 64
    """Episodes stepped in lockstep in one simulator (ours). Every episode draws its noise
    from streams of its own and moves in a physics space of its own, so it changes nothing an
    episode scores: only speed and memory."""
    chunk: int = 0
    """Evolution and pilot episodes per worker task (ours; 0: ``batch``). A chunk larger than
    ``batch`` keeps the batch full: a finished episode's slot takes the chunk's next pending
    one, instead of stepping finished robots until the longest episode ends. Like ``batch`` it
    sets which slot runs an episode, which changes nothing the episode scores."""
    workers: int = 0
    """Worker processes; 0 means every core (ours); never changes the results."""
    backend: str = "process"
    """Evaluation backend: serial, process or ray (ours)."""
