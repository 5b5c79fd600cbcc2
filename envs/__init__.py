"""Sparse-reward robot environments of the suite (gymnasium ≥ 1.0) and their RL info."""
