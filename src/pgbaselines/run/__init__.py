"""Running grids: experiment TOML → resolved trial configs → runner → one trial each → run store.

``config`` reads and resolves experiments, ``runner`` schedules trials (local pool or
``ray_backend``), ``trial`` trains and evaluates one (env, baseline, seed), ``store`` owns the
run folder (atomic files, locks, completeness), ``probe`` measures an untrained policy.
"""
