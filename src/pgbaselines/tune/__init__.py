"""Equal-budget hyperparameter tuning of every baseline with Optuna (``pgbaselines tune``).

``space`` parses the experiment's ``[tune]`` table, ``plan`` turns it into one study per
(env, baseline) with the budget-parity check, ``objective`` runs a tuning trial through the
suite's own trial machinery, ``study`` owns the Optuna storage, resume and workers, ``tuned``
writes ``tuned.toml`` and ``cli`` is the command.
"""
