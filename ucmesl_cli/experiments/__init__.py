"""Evaluation experiments: methods, runs, statistics and tables (Sec. 7.6-7.8)."""
