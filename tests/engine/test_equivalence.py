"""The vectorised engine against SB3's PPO: one iteration from the same weights, rollout and
minibatch order gives SB3's weights; a seed's trial does not depend on the other seeds of its cell."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.logger import configure

from pgbaselines.engine.cell import CellTrainer
from pgbaselines.envs import copy_seeds
from pgbaselines.run.cell import run_cell
from pgbaselines.run.config import EvalConfig, PPOConfig, TrialConfig
from pgbaselines.run.trial import build_model

PPO = PPOConfig(n_steps=64, batch_size=16, n_epochs=3, log_std_init=-1.3862943611198906,
                normalize_observations=True)


def _trial(seed: int = 0, env_id: str = "pgbaselines/CarNav-v1", baseline: str = "vpi",
           baseline_config: dict | None = None, **ppo: object) -> TrialConfig:
    return TrialConfig(experiment="t", env_id=env_id, baseline=baseline, seed=seed, iterations=2,
                       ppo=dataclasses.replace(PPO, **ppo), eval=EvalConfig(every_iterations=1, episodes=3),
                       baseline_config=baseline_config or {}, engine="vectorized", save_model=False)


TINY_OC = {"n_starts": 6, "terminal_samples": 60, "horizon": 10, "keep_unconverged": True, "steps": 60,
           "n_workers": 1, "progress": False, "acceptance_paths": 2, "require_acceptance": False}


class _FixedOrders:
    """Stands in for a generator: hands out the given permutations in turn."""

    def __init__(self, orders: list[np.ndarray]) -> None:
        self.orders = list(orders)

    def permutation(self, n: int) -> np.ndarray:
        return self.orders.pop(0)


def _sb3_params(policy) -> th.Tensor:
    return th.cat([p.detach().reshape(-1) for _, p in policy.named_parameters()])


@pytest.mark.parametrize("ppo", [{}, {"target_kl": 0.002}, {"n_envs": 2, "batch_size": 20},
                                 {"baseline": "oc", "env_id": "pgbaselines/QuadTrap-v1", "n_envs": 2}],
                         ids=["paper-settings", "target-kl", "two-envs-partial-minibatch", "oc-quadtrap"])
def test_one_iteration_matches_sb3(monkeypatch: pytest.MonkeyPatch, ppo: dict, tmp_path: Path) -> None:
    if ppo.get("baseline") == "oc":
        ppo = {**ppo, "baseline_config": {**TINY_OC, "cache_dir": str(tmp_path / "oc")}}
    trial = _trial(**ppo)
    sb3 = build_model(trial)
    trainer = CellTrainer([build_model(trial)], [trial.seed], trial.env_id, trial.env_config, trial.ppo, "v2")
    assert th.equal(trainer.net.flat[0].detach(), _sb3_params(sb3.policy))  # the same initial weights
    rollout = trainer.collector.collect()
    # SB3's buffer filled with the engine's rollout, then SB3's own returns and advantages
    buf = sb3.rollout_buffer
    buf.reset()
    for step in range(trial.ppo.n_steps):
        buf.add(rollout.observations[step], rollout.actions[step], rollout.rewards[step],
                rollout.episode_starts[step], th.as_tensor(rollout.values[step]),
                th.as_tensor(rollout.log_probs[step]))
    buf.compute_returns_and_advantage(th.as_tensor(rollout.last_values), rollout.last_dones)
    sb3._last_obs = rollout.last_observations
    sb3._outcomes.ends = dict(rollout.episode_ends[0])  # what SB3's callbacks saw during the rollout
    sb3._time_limits.ends = dict(rollout.truncations[0])
    sb3.set_logger(configure(None, [""]))
    n = trial.ppo.n_steps * trial.ppo.n_envs
    rng = np.random.default_rng(5)
    orders = [rng.permutation(n) for _ in range(trial.ppo.n_epochs)]
    handed = list(orders)
    monkeypatch.setattr(np.random, "permutation", lambda size: handed.pop(0))
    sb3.train()
    monkeypatch.undo()
    trainer.order_rngs = [_FixedOrders(orders)]
    engine_metrics = trainer.update(rollout)[0]
    ours = trainer.net.flat[0].detach()
    theirs = _sb3_params(sb3.policy)
    assert not th.equal(theirs, _sb3_params(build_model(trial).policy))  # the iteration did train
    np.testing.assert_allclose(ours.numpy(), theirs.numpy(), rtol=0, atol=2e-6)
    for key in ("train/value_loss", "train/approx_kl", "train/clip_fraction", "train/n_updates",
                "advantage/mean", "pg/variance"):
        np.testing.assert_allclose(engine_metrics[key], sb3.last_iteration_metrics[key], rtol=1e-4, err_msg=key)
    gaps = [k for k in engine_metrics if k.startswith("value_gap/")]
    assert len(gaps) == 16 and list(sb3.last_iteration_metrics).index(gaps[0]) == list(engine_metrics).index(gaps[0])
    assert sum(engine_metrics[k] for k in gaps if k.endswith("_episodes")) == len(rollout.episode_ends[0])
    assert rollout.episode_ends[0] or "QuadTrap" not in trial.env_id  # the untrained quadrotor ends episodes
    for key in gaps:  # the value the advantage used against the return, the same numbers on both engines
        assert engine_metrics[key] == sb3.last_iteration_metrics[key] or (
            np.isnan(engine_metrics[key]) and np.isnan(sb3.last_iteration_metrics[key])), key
    extractor = sb3.policy.features_extractor
    np.testing.assert_array_equal(trainer.net.obs_mean[0], extractor.mean.numpy())
    np.testing.assert_array_equal(trainer.net.obs_var[0], extractor.var.numpy())


def _cell_numbers(seeds: list[int], tmp_path: Path, baseline: str = "vpi") -> dict[int, list[dict[str, str]]]:
    import csv

    trials = [_trial(seed, baseline=baseline) for seed in seeds]
    folders = []
    for t in trials:
        folder = tmp_path / f"{'-'.join(map(str, seeds))}" / f"seed-{t.seed}"
        folder.mkdir(parents=True)
        folders.append(folder)
    run_cell(trials, folders)
    out = {}
    for t, folder in zip(trials, folders, strict=True):
        rows = []
        for name in ("progress.csv", "eval.csv"):
            with (folder / name).open() as fh:
                rows += [{k: v for k, v in row.items() if k not in ("time/wall_seconds", "train/update_seconds")}
                         for row in csv.DictReader(fh)]
        out[t.seed] = rows
    return out


def test_a_seed_does_not_depend_on_its_cell(tmp_path: Path) -> None:
    alone = _cell_numbers([3], tmp_path)
    together = _cell_numbers([0, 3, 7], tmp_path)
    assert alone[3] == together[3]  # bit for bit: every logged number of seed 3
    assert together[0] != together[3]


def test_seeds_share_no_env_stream() -> None:
    copies = [set(copy_seeds(seed, 4)) for seed in range(50)]
    assert all(not (a & b) for i, a in enumerate(copies) for b in copies[i + 1:])
    assert copy_seeds(5, 1) == [5] == copy_seeds(5, 1, "v1")  # one copy: the scheme changes nothing
    assert copy_seeds(5, 3, "v1") == [5, 6, 7]


def test_buffer_type_is_sb3s() -> None:
    # the equivalence test above relies on filling SB3's own buffer class
    assert isinstance(build_model(_trial()).rollout_buffer, RolloutBuffer)


def test_rollout_matches_sb3_collect_rollouts() -> None:
    """SB3's own ``collect_rollouts``, its action samples replaced by the engine's (same noise),
    fills its buffer with the engine's rollout: observations, actions, rewards with the time-limit
    bootstrap, episode starts, values, log-probabilities and the bootstrap after the last step."""
    from stable_baselines3.common.callbacks import CallbackList

    # QuadTrap with a short time limit: several truncations (bootstrapped) and crashes per rollout
    trial = dataclasses.replace(_trial(env_id="pgbaselines/QuadTrap-v1", n_steps=256),
                                env_config={"max_episode_steps": 40})
    engine = CellTrainer([build_model(trial)], [trial.seed], trial.env_id, trial.env_config, trial.ppo, "v2")
    sb3 = build_model(trial)
    ours = engine.collector.collect()
    replay = np.random.default_rng(np.random.SeedSequence([trial.seed, 1]))  # the engine's noise stream
    eps = replay.standard_normal((trial.ppo.n_steps, 1, 2), dtype=np.float32)
    step = {"t": 0}

    def engine_forward(obs: th.Tensor, deterministic: bool = False):
        a, v, lp = engine_copy.act(obs.numpy()[None], eps[None, step["t"]])
        step["t"] += 1
        return th.as_tensor(a[0]), th.as_tensor(v[0]), th.as_tensor(lp[0])

    engine_copy = CellTrainer([build_model(trial)], [trial.seed], trial.env_id, trial.env_config, trial.ppo, "v2").net
    sb3.policy.forward = engine_forward
    sb3.set_logger(configure(None, [""]))
    sb3._setup_learn(trial.ppo.n_steps, callback=None)
    callback = CallbackList([])
    callback.init_callback(sb3)
    assert sb3.collect_rollouts(sb3.env, callback, sb3.rollout_buffer, trial.ppo.n_steps)
    buf = sb3.rollout_buffer
    truncated = sum(len(t) for t in ours.truncations)
    assert truncated >= 2 and ours.episode_starts[1:].sum() >= 4
    for name in ("observations", "actions", "episode_starts"):
        assert np.array_equal(getattr(ours, name), getattr(buf, name)), name
    for name in ("rewards", "values", "log_probs"):
        np.testing.assert_allclose(getattr(ours, name), getattr(buf, name), rtol=1e-5, atol=1e-4, err_msg=name)
    np.testing.assert_allclose(ours.last_values, buf.last_values, rtol=1e-5, atol=1e-4)
    assert np.array_equal(ours.last_dones, buf.last_dones)


def test_fast_tanh_is_tanh_with_its_gradient() -> None:
    """The update's tanh (NumPy's kernel) against torch's: values to float32 rounding, and the
    gradient checked numerically in float64; non-contiguous inputs too."""
    from pgbaselines.engine.stacked import fast_tanh

    x = th.randn(3, 5, 8).transpose(1, 2)
    th.testing.assert_close(fast_tanh(x), th.tanh(x), rtol=0, atol=2e-7)
    x64 = th.randn(4, 6, dtype=th.float64, requires_grad=True)
    assert th.autograd.gradcheck(fast_tanh, (x64,))
