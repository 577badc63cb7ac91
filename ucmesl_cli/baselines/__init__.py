"""Baseline methods (Sec. 7.4)."""
