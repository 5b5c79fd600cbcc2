"""The value-against-return diagnostics (``harness.metrics.value_return_gaps``): a synthetic
rollout of known rewards and values gives the hand-computed gap per outcome; the sb3 engine
tags each ended episode at its buffer row."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pgbaselines.baselines.batch import Rollout, TimeLimitEnd
from pgbaselines.harness.metrics import VALUE_GAP_STEPS, episode_label, value_return_gaps


def _rollout() -> Rollout:
    """Two envs, six steps, γ = 0.5. Env 0: an episode over steps 0–2 ending in a collision
    (rewards 0, 0, −10), then one over steps 3–5 reaching the goal (0, 0, 100). Env 1: an episode
    begun before the rollout, cut by the time limit at step 1 (SB3 added γ V^π = 7 to its reward
    0 there), then one still running."""
    rewards = np.array([[0, 0], [0, 7], [-10, 0], [0, 0], [0, 0], [100, 0]], dtype=np.float32)
    values = np.array([[1, 10], [2, 20], [3, 30], [4, 40], [5, 50], [6, 60]], dtype=np.float32)
    starts = np.zeros((6, 2), dtype=np.float32)
    starts[0, 0] = starts[3, 0] = starts[2, 1] = 1.0
    z = np.zeros((6, 2), dtype=np.float32)
    return Rollout(observations=np.zeros((6, 2, 1), np.float32), actions=np.zeros((6, 2, 1), np.float32),
                   rewards=rewards, episode_starts=starts, values=values, log_probs=z, returns=z,
                   critic_advantages=z, last_observations=np.zeros((2, 1), np.float32),
                   last_values=np.zeros(2, np.float32), last_dones=np.zeros(2, bool), gamma=0.5, gae_lambda=0.95,
                   truncations={(1, 1): TimeLimitEnd(np.zeros(1, np.float32), 0.0)},
                   episode_ends={(2, 0): "collision", (5, 0): "goal", (1, 1): "timeout"})


def test_gap_per_outcome_by_hand():
    r = _rollout()
    got = value_return_gaps(r, r.values)
    # collision: G_2 = −10, G_1 = −5, G_0 = −2.5 (the episode's first step ends the window);
    # V − G = 13, 7, 3.5
    assert got["value_gap/collision"] == pytest.approx((13 + 7 + 3.5) / 3)
    assert got["value_gap/collision_value"] == pytest.approx(2.0)
    assert got["value_gap/collision_return"] == pytest.approx(-17.5 / 3)
    assert got["value_gap/collision_episodes"] == 1.0
    # goal: G = 100, 50, 25 at steps 5, 4, 3; V − G = −94, −45, −21
    assert got["value_gap/goal"] == pytest.approx((-94 - 45 - 21) / 3)
    # timeout: the env's own reward (0), not SB3's bootstrapped 7; the steps before the rollout are not in it
    assert got["value_gap/timeout"] == pytest.approx((20 + 10) / 2)
    assert got["value_gap/timeout_return"] == 0.0
    assert math.isnan(got["value_gap/trap"]) and got["value_gap/trap_episodes"] == 0.0


def test_window_keeps_the_last_steps_only():
    r = _rollout()
    got = value_return_gaps(r, r.values, window=2)
    assert got["value_gap/collision"] == pytest.approx((13 + 7) / 2)  # steps 2 and 1
    assert got["value_gap/goal"] == pytest.approx((-94 - 45) / 2)
    assert VALUE_GAP_STEPS == 20


def test_other_values_and_bad_shapes():
    r = _rollout()
    shifted = value_return_gaps(r, r.values + 100.0)  # an optimistic value: every gap 100 larger
    base = value_return_gaps(r, r.values)
    assert shifted["value_gap/collision"] == pytest.approx(base["value_gap/collision"] + 100.0)
    assert shifted["value_gap/collision_return"] == base["value_gap/collision_return"]
    with pytest.raises(ValueError, match=r"value estimates of shape \(6,\), expected \(6, 2\)"):
        value_return_gaps(r, np.zeros(6))
    unlabelled = dataclasses.replace(r, episode_ends={(2, 0): ""})  # an episode with no outcome flag
    assert all(v == 0.0 for k, v in value_return_gaps(unlabelled, r.values).items() if k.endswith("_episodes"))


@pytest.mark.parametrize(("info", "label"), [
    ({"is_success": True}, "goal"), ({"is_collision": True}, "collision"), ({"is_trap": True}, "trap"),
    ({"TimeLimit.truncated": True}, "timeout"), ({"is_timeout": True}, "timeout"), ({}, "")])
def test_episode_label(info, label):
    assert episode_label(info) == label


def test_sb3_engine_tags_each_end_at_its_buffer_row():
    from pgbaselines.run.config import EvalConfig, PPOConfig, TrialConfig
    from pgbaselines.run.trial import build_model

    trial = TrialConfig(experiment="t", env_id="pgbaselines/QuadTrap-v1", baseline="vpi", seed=0, iterations=1,
                        ppo=PPOConfig(n_steps=128, batch_size=64, n_epochs=1, n_envs=2),
                        eval=EvalConfig(every_iterations=1, episodes=1), save_model=False)
    model = build_model(trial)
    seen: list[dict[tuple[int, int], str]] = []
    original = model._rollout_view

    def view() -> Rollout:
        r = original()
        seen.append(dict(r.episode_ends))
        return r

    model._rollout_view = view  # type: ignore[method-assign]
    model.learn(total_timesteps=256)
    ends = seen[0]
    assert ends, "the untrained quadrotor ends episodes within 128 steps"
    starts = model.rollout_buffer.episode_starts
    for step, env in ends:  # the next row of that env starts a new episode
        assert step + 1 == 128 or starts[step + 1, env] == 1.0
    assert sum(1 for s in range(1, 128) for e in range(2) if starts[s, e]) == sum(1 for s, _ in ends if s < 127)
    m = model.last_iteration_metrics
    assert sum(m[f"value_gap/{lab}_episodes"] for lab in ("goal", "trap", "collision", "timeout")) == len(ends)
