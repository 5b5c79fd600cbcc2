"""A vectorised seed's model.zip is an sb3 trial's: the weights and the Adam state (step count and
both moments), so training continued from the file goes where the engine would have gone."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure

from pgbaselines.engine.cell import CellTrainer
from pgbaselines.envs import make_vec
from pgbaselines.run.config import EvalConfig, PPOConfig, TrialConfig
from pgbaselines.run.trial import build_model, load_trial_model, run_trial

PPO = PPOConfig(n_steps=64, batch_size=16, n_epochs=3, log_std_init=-1.3862943611198906,
                normalize_observations=True)
STEPS_PER_ITERATION = 3 * 4  # Adam steps: n_epochs × minibatches of 16 in 64


def _trial(seed: int, engine: str = "vectorized") -> TrialConfig:
    return TrialConfig(experiment="t", env_id="pgbaselines/CarNav-v1", baseline="vpi", seed=seed, iterations=2,
                       ppo=PPO, eval=EvalConfig(every_iterations=0, episodes=2), engine=engine)


class _FixedOrders:
    def __init__(self, orders: list[np.ndarray]) -> None:
        self.orders = list(orders)

    def permutation(self, n: int) -> np.ndarray:
        return self.orders.pop(0)


def _params(policy) -> th.Tensor:
    return th.cat([p.detach().reshape(-1) for p in policy.parameters()])


def _load(trial: TrialConfig, path: Path):
    return load_trial_model(trial, path, make_vec(trial.env_id, 1, seed=0))


def _adam(model) -> tuple[list[float], th.Tensor, th.Tensor]:
    state = model.policy.optimizer.state_dict()["state"]
    keys = sorted(state)
    return ([float(state[k]["step"]) for k in keys], th.cat([state[k]["exp_avg"].reshape(-1) for k in keys]),
            th.cat([state[k]["exp_avg_sq"].reshape(-1) for k in keys]))


def _continue_in_sb3(model, rollout, seed_index: int, orders, monkeypatch) -> None:
    """One SB3 ``train()`` of ``model`` on seed ``seed_index``'s part of the engine's rollout, with
    the given minibatch orders (as ``tests/engine/test_equivalence.py``)."""
    part = slice(seed_index, seed_index + 1)  # one env copy per seed
    buf = model.rollout_buffer
    buf.reset()
    for step in range(PPO.n_steps):
        buf.add(rollout.observations[step, part], rollout.actions[step, part], rollout.rewards[step, part],
                rollout.episode_starts[step, part], th.as_tensor(rollout.values[step, part]),
                th.as_tensor(rollout.log_probs[step, part]))
    buf.compute_returns_and_advantage(th.as_tensor(rollout.last_values[part]), rollout.last_dones[part])
    model._last_obs = rollout.last_observations[part]
    model.set_logger(configure(None, [""]))
    handed = list(orders)
    monkeypatch.setattr(np.random, "permutation", lambda size: handed.pop(0))
    model.train()
    monkeypatch.undo()


def test_a_vectorized_model_file_holds_its_adam_state_and_continues_as_the_engine(tmp_path, monkeypatch):
    trials = [_trial(0), _trial(1)]
    trainer = CellTrainer([build_model(t) for t in trials], [0, 1], trials[0].env_id, None, PPO, "v3")
    trainer.plan(3)
    trainer.iterate()
    trainer.iterate()
    trainer.save(1, tmp_path / "model.zip")
    loaded = _load(trials[1], tmp_path / "model.zip")
    steps, exp_avg, exp_avg_sq = _adam(loaded)
    # bit for bit: seed 1's row of the stacked Adam, in SB3's parameter order
    assert steps == [2.0 * STEPS_PER_ITERATION] * len(steps) == [float(trainer.optimizer.steps[1])] * len(steps)
    assert th.equal(exp_avg, trainer.optimizer.exp_avg[0][1])
    assert th.equal(exp_avg_sq, trainer.optimizer.exp_avg_sq[0][1])
    assert th.equal(_params(loaded.policy), trainer.net.flat[1].detach())
    # the third iteration: the engine on both seeds, SB3 from the file on seed 1's rollout
    rollout = trainer.collector.collect()
    rng = np.random.default_rng(9)
    orders = [[rng.permutation(PPO.n_steps) for _ in range(PPO.n_epochs)] for _ in range(2)]
    fresh = _load(trials[1], tmp_path / "model.zip")
    fresh.policy.optimizer.state.clear()  # the file as it was before: no optimiser state
    _continue_in_sb3(loaded, rollout, 1, orders[1], monkeypatch)
    _continue_in_sb3(fresh, rollout, 1, orders[1], monkeypatch)
    trainer.order_rngs = [_FixedOrders(o) for o in orders]
    trainer.update(rollout)
    engine = trainer.net.flat[1].detach().numpy()
    np.testing.assert_allclose(_params(loaded.policy).numpy(), engine, rtol=0, atol=2e-6)
    assert np.abs(_params(fresh.policy).numpy() - engine).max() > 1e-4  # without the state it goes elsewhere
    assert _adam(loaded)[0][0] == 3.0 * STEPS_PER_ITERATION
    trainer.close()


def test_both_engines_write_the_same_optimiser_state_and_both_continue(tmp_path):
    sb3_dir, vec_dir = tmp_path / "sb3", tmp_path / "vec"
    sb3_dir.mkdir(), vec_dir.mkdir()
    sb3_trial = _trial(4, engine="sb3")
    run_trial(sb3_trial, sb3_dir)
    trainer = CellTrainer([build_model(_trial(4))], [4], sb3_trial.env_id, None, PPO, "v3")
    trainer.plan(2)
    trainer.iterate()
    trainer.iterate()
    trainer.save(0, vec_dir / "model.zip")
    trainer.close()
    models = {"sb3": _load(sb3_trial, sb3_dir / "model.zip"), "vectorized": _load(_trial(4), vec_dir / "model.zip")}
    layouts = {}
    for name, model in models.items():
        state = model.policy.optimizer.state_dict()
        layouts[name] = ([sorted(s) for s in state["state"].values()],
                         [tuple(s["exp_avg"].shape) for s in state["state"].values()],
                         [(g["lr"], g["eps"], g["betas"]) for g in state["param_groups"]])
        assert _adam(model)[0] == [2.0 * STEPS_PER_ITERATION] * len(state["state"]), name
    assert layouts["sb3"] == layouts["vectorized"]
    for name, model in models.items():  # SB3's own learn() from the file goes on from step 24
        model.set_env(make_vec(sb3_trial.env_id, 1, seed=4))
        model.learn(PPO.n_steps, reset_num_timesteps=False)
        assert _adam(model)[0][0] == 3.0 * STEPS_PER_ITERATION, name


@pytest.mark.parametrize("index", [0, 1])
def test_a_seed_that_has_not_stepped_saves_no_state(tmp_path, index):
    trainer = CellTrainer([build_model(_trial(s)) for s in (0, 1)], [0, 1], "pgbaselines/CarNav-v1", None, PPO, "v3")
    trainer.save(index, tmp_path / "model.zip")
    trainer.close()
    assert _load(_trial(index), tmp_path / "model.zip").policy.optimizer.state_dict()["state"] == {}


def test_the_state_needs_the_seeds_own_parameters():
    trainer = CellTrainer([build_model(_trial(0))], [0], "pgbaselines/CarNav-v1", None, PPO, "v3")
    other = dataclasses.replace(_trial(0), ppo=dataclasses.replace(PPO, net_arch=(8,)))
    with pytest.raises(ValueError, match="the optimizer holds"):
        trainer.optimizer.write_seed_state(0, build_model(other).policy.optimizer)
    trainer.close()
