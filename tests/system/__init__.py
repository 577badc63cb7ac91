"""System tests: the simulated mission scored with the reference controllers."""
