"""Baseline controllers of Sec. 7.4 (Frontier+PID)."""
