"""Names the command line shows before any numerical module is loaded."""

from __future__ import annotations

ABLATION_VARIANTS = ("full", "no-semantics", "no-uncertainty", "fixed-best", "fixed-random",
                     "rule-only", "no-dwell")
"""The variants of ``ucmesl ablate`` (Table 3 order): the keys of
``experiments.ablation.VARIANTS``."""
