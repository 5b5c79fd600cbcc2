"""The vectorised PPO engine: every seed of one grid cell trained in one process.

K seeds of one (env, baseline) cell share one process: their actor-critic parameters are
stacked along a leading seed axis (``stacked``), one batched env holds every seed's copies and
one forward per env step serves all seeds (``rollout``), and each minibatch step updates all
seeds at once with per-seed gradient clipping, Adam state (``pgbaselines.nn``) and ``target_kl``
stop (``update``). ``cell`` ties them to the per-seed SB3 models that hold each seed's initial
weights, its baseline and its saved model file. What the engine reproduces of SB3's PPO, and
where it differs, is listed in ``docs/engine.md``.
"""
