"""Stacked networks: K seeds' networks of one architecture trained as one, their parameters in one
(K, P) leaf on a leading seed axis (``stacked``), with per-seed gradient clipping and one Adam
state per seed (``optim``). The vectorised engine's actor-critic and the batched forms of the Stein
and Q-Prop baselines are built on it, so it sits below both: it needs torch and numpy and nothing
of the suite beyond ``pgbaselines.core`` (``tests/test_layout.py``)."""
