"""The batched forms of the action-dependent baselines (``Baseline.seed_group``) against their
own per-seed hooks: the same cell trained both ways for two iterations gives the same
advantages, diagnostics, policies and networks (to float32 rounding: stacked matmuls sum in
another order), for every toggle of each baseline, and the stacked state goes back into each
seed's instance for saving."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch as th

from pgbaselines.engine.cell import CellTrainer
from pgbaselines.run.config import EvalConfig, PPOConfig, TrialConfig
from pgbaselines.run.trial import build_model

SEEDS = (0, 3)
VOLATILE = ("train/update_seconds",)
CONFIGS = {
    "stein": [{}, {"unbiased": True}, {"objective": "minvar", "phi_steps": 5}, {"extra_sample": True},
              {"objective": "minvar", "extra_sample": True, "phi_steps": 5}, {"state_only": True},
              {"target_scale": "popart"}, {"loss_form": "reference"}],
    "qprop": [{}, {"eta": "ones"}, {"eta": "aggressive", "analytic_scale": "one"}],
}
CASES = [(name, config) for name, configs in CONFIGS.items() for config in configs]


def _trainer(baseline: str, config: dict, env_id: str) -> CellTrainer:
    small = {"stein": {"phi_steps": 10}, "qprop": {"critic_steps": 10}}[baseline]
    trials = [TrialConfig(experiment="t", env_id=env_id, baseline=baseline, seed=s, iterations=2,
                          ppo=dataclasses.replace(PPOConfig(), n_steps=64, batch_size=32, n_epochs=2),
                          eval=EvalConfig(), baseline_config={**small, **config}, engine="vectorized")
              for s in SEEDS]
    trainer = CellTrainer([build_model(t) for t in trials], list(SEEDS), env_id, None, trials[0].ppo, "v2")
    trainer.plan(2)
    return trainer


@pytest.mark.parametrize(("baseline", "config"), CASES, ids=[f"{b}-{c}" for b, c in CASES])
def test_seed_group_equals_the_per_seed_hooks(baseline: str, config: dict) -> None:
    env_id = "pgbaselines/QuadTrap-v1"
    batched = _trainer(baseline, config, env_id)
    per_seed = _trainer(baseline, config, env_id)
    assert batched.group is not None
    per_seed.group, per_seed.batched = None, False
    for _ in range(2):
        got, want = batched.iterate(), per_seed.iterate()
        for g, w in zip(got, want, strict=True):
            assert g.keys() == w.keys()
            for key in g:
                if key not in VOLATILE:
                    np.testing.assert_allclose(g[key], w[key], rtol=2e-3, atol=2e-4, err_msg=key)
    th.testing.assert_close(batched.net.flat, per_seed.net.flat, rtol=1e-3, atol=1e-5)
    batched.group.sync()
    for b, w in zip(batched.baselines, per_seed.baselines, strict=True):
        mine, theirs = b.state_dict(), w.state_dict()
        nets = ("phi",) if baseline == "stein" else ("q", "q_target")
        for net in nets:
            a = mine[net] if baseline == "stein" else mine["critic"][net]
            z = theirs[net] if baseline == "stein" else theirs["critic"][net]
            for key in a:
                th.testing.assert_close(a[key], z[key], rtol=1e-3, atol=1e-5, msg=f"{net}.{key}")
        if baseline == "stein":  # the stored scale of φ's last fit
            assert mine["scale"] == pytest.approx(theirs["scale"], rel=1e-5)
        opt = mine["optimizer"] if baseline == "stein" else mine["critic"]["optimizer"]
        ref = theirs["optimizer"] if baseline == "stein" else theirs["critic"]["optimizer"]
        assert opt["state"].keys() == ref["state"].keys()
        for k in opt["state"]:
            assert float(opt["state"][k]["step"]) == float(ref["state"][k]["step"])
            th.testing.assert_close(opt["state"][k]["exp_avg_sq"], ref["state"][k]["exp_avg_sq"], rtol=2e-2,
                                    atol=1e-9)
