"""Baselines of Sec. 7.4: Frontier+PID (``frontier_pid``) and end-to-end PPO/SAC (``rl``)."""
