"""``qprop``: Q-Prop (Gu et al., ICLR 2017, "Q-Prop: Sample-efficient policy gradient with an
off-policy critic").

An off-policy critic Q_w(s, a) gives the first-order Taylor control variate around the old
policy mean μ(s),

    Ā(s, a) = ∇_a Q_w(s, a)|_{a=μ(s)} · (a − μ(s)),

whose expectation under π is known analytically: E_a[∇_θ log π(a|s) Ā(s, a)] =
∇_a Q_w(s, μ(s)) · ∇_θ μ_θ(s) = ∇_θ Q_w(s, μ_θ(s)). Hence

    ∇J = E[ ∇_θ log π(a|s) (Â − η Ā) ] + E[ η ∇_θ Q_w(s, μ_θ(s)) ],                    (1)

unbiased for η = 1 (``ones``) and a Q_w independent of the batch (in the harness the rollout is
in the replay before ``fit_before_update`` fits Q_w, so Q_w has seen the batch it corrects: a
share ≈ batch / replay size of its TD draws; ``pgbaselines check-estimators``' "qprop-ones refit"
row measures that order, "qprop-ones" a frozen Q_w). The paper's adaptive
variants pick η per sample from the sign of Â · Ā: ``conservative`` η = 1[Â Ā > 0] (default,
the paper's best) and ``aggressive`` η = sign(Â Ā); an η that depends on the sampled action
is no longer covered by (1), which ``pgbaselines check-estimators`` quantifies.

In the harness ``advantages`` returns Â − η Ā (Â = the critic's GAE advantage) and the actor
loss is PPO's clipped surrogate minus c · mean(η Q_w(s, μ_θ(s))), Q_w frozen (gradient into θ
through μ_θ only). ``analytic_scale = "std"`` (default) sets c = 1/(std_mb(Â − ηĀ) + 1e-8), the
number SB3 divides the minibatch's advantages by: the surrogate carries the first term of (1)
divided by it, so the analytic term must be divided by the same number or the η Ā subtracted
there and the η ∇Q_w added back here no longer cancel (the estimator turns biased, by the
factor std_mb). ``"one"`` (c = 1) is the paper's unnormalised form, right when PPO does not
normalise advantages. When the harness does not normalise, ``"std"`` also uses c = 1.

Critic: ``StateActionMLP`` 100×100 ReLU, action at the second layer, Adam 1e-3, minibatch 64,
DDPG-style TD(0) (Lillicrap et al. 2016) on SB3's ``ReplayBuffer``, fed every env step by
the rollout itself before each fit (``_replay.feed_replay``) with the unclipped policy action and the
true next state::

    y = reward_scale · r + γ (1 − done) Q′(s′, μ_θ(s′)),   Q′ ← τ Q_w + (1 − τ) Q′ per step,

with time-limit ends (``TimeLimit.truncated``) not terminal. Q_w estimates reward_scale · Q^π,
so Ā and the analytic term use Q_w / reward_scale (in the units of Â).

Q_w sees the action the env executes, clip(a) to the action space's bounds, everywhere: its
TD inputs, μ_θ(s′) in the targets, the Taylor point and the analytic term (``BoxedActionQ``).
Q^π(s, a) = Q^π(s, clip(a)) exactly, since the env clips; the off-policy critics of
stable-baselines3 (DDPG, TD3, SAC) likewise only ever see in-box actions. Fed the unclipped
Gaussian samples and μ_θ(s′), a ReLU Q_w extrapolates linearly outside the box into its own
bootstrapped targets, and on QuadTrap, where the thrust means run into the bounds, its TD loss
diverged. ∇_a Q_w∘clip is 0 along a clipped dimension, in Ā and in ∇_θ Q_w(s, clip(μ_θ)) alike,
so (1) still holds (Ā stays linear in a with an action-independent slope).

Written once, for K seeds (``QPropGroup``): every seed's Q_w, Q′ and Adam stacked (``_stacked``,
``pgbaselines.nn``), one TD step and one frozen analytic term per call for all the seeds of a
vectorised cell; a seed alone (the sb3 harness) runs the same group with K = 1. Each seed keeps
its own replay buffer (fed with its own rollout, ``_replay.feed_replay``) and its own sampling generator, so it draws
the same transitions whichever seeds share its group.

Defaults: the paper takes one critic step per environment sample; ``critic_steps = 256`` keeps
an iteration within 2× a ``vpi`` iteration (``pgbaselines perf baselines`` measures it). τ = 0.001,
buffer 10⁶ and reward scale 0.1 are the DDPG settings Q-Prop's critic used. Observations are
stored as the policy saw them (so with ``VecNormalize`` old data keeps old statistics).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer

from pgbaselines.baselines._action_dependent import (
    ActionDependentBaseline,
    ActionDependentSeedGroup,
    harness_scales,
)
from pgbaselines.baselines._nets import (
    action_gradient,
    control_variate_stats,
    derive_seed,
    frozen_call,
    make_network,
)
from pgbaselines.baselines._replay import feed_replay, load_replay_state, replay_bytes, replay_state
from pgbaselines.baselines._stacked import StackedStateActionMLP
from pgbaselines.baselines.base import Baseline, BaselineContext, SeedPolicies, SeedRollouts, StackedMinibatch
from pgbaselines.baselines.estimators import EstimatorCase, EstimatorSetting
from pgbaselines.baselines.registry import register_baseline
from pgbaselines.core.config_tools import doc_field
from pgbaselines.nn.optim import StackedAdam

EtaMode = Literal["ones", "conservative", "aggressive"]


@dataclass(frozen=True)
class QPropConfig:
    """Knobs of Q-Prop (see the module docstring for the equations)."""

    eta: EtaMode = doc_field("conservative", "per-sample η: 1 | 1[ÂĀ > 0] | sign(ÂĀ)")
    analytic_scale: Literal["std", "one"] = doc_field("std", "c = 1/std_mb(Â − ηĀ) (SB3 normalisation) | 1")
    critic_steps: int = doc_field(256, "TD gradient steps per iteration (paper: one per sample; cost ≤ 2× vpi)")
    critic_lr: float = doc_field(1e-3, "Adam learning rate of Q_w (paper)")
    critic_batch_size: int = doc_field(64, "TD minibatch (paper)")
    tau: float = doc_field(0.001, "soft target update (DDPG)")
    reward_scale: float = doc_field(0.1, "Q_w is trained on reward_scale · r (DDPG)")
    buffer_size: int = doc_field(1_000_000, "replay capacity in transitions (DDPG)")
    hidden_sizes: tuple[int, int] = doc_field((100, 100), "Q_w's two ReLU layers (paper)")

    def __post_init__(self) -> None:
        if self.critic_steps < 0:
            raise ValueError(f"critic_steps must be >= 0, got {self.critic_steps}")
        if self.critic_batch_size < 1 or self.buffer_size < 1:
            raise ValueError("critic_batch_size and buffer_size must be >= 1")
        if not 0 < self.tau <= 1:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        if not self.critic_lr > 0 or not self.reward_scale > 0:
            raise ValueError("critic_lr and reward_scale must be > 0")
        if min(self.hidden_sizes) < 1:
            raise ValueError(f"hidden_sizes must be positive, got {self.hidden_sizes}")


# ---- the estimator's terms as pure functions ------------------------------------------------------
def taylor_control_variate(
    q: Any, obs: th.Tensor, actions: th.Tensor, mu: th.Tensor, reward_scale: float = 1.0
) -> tuple[th.Tensor, th.Tensor]:
    """(Ā, ∇_a Q) with Ā = ∇_a Q_w(s, μ)/reward_scale · (a − μ) per sample; no graph kept.
    ``q``: a module or a stacked network's callable, (…, N, ·) inputs."""
    _, grad = action_gradient(q, obs, mu.detach())
    grad = grad / reward_scale
    return (grad * (actions - mu.detach())).sum(dim=-1).detach(), grad.detach()


def qprop_eta(adv: th.Tensor, cv: th.Tensor, mode: EtaMode) -> th.Tensor:
    """η per sample: ``ones`` 1, ``conservative`` 1[Â·Ā > 0], ``aggressive`` sign(Â·Ā)."""
    if mode == "ones":
        return th.ones_like(adv)
    product = adv * cv
    if mode == "conservative":
        return (product > 0).to(adv.dtype)
    if mode == "aggressive":
        return th.sign(product)
    raise ValueError(f"unknown eta mode {mode!r}")


def qprop_analytic_term(q: Any, obs: th.Tensor, mu_theta: th.Tensor, reward_scale: float = 1.0) -> th.Tensor:
    """Q_w(s, μ_θ(s))/reward_scale per sample with Q_w frozen; its θ-gradient is
    ∇_a Q_w(s, μ_θ) · ∇_θ μ_θ(s), the analytic half of (1). ``q``: a module, or a stacked
    network's frozen callable."""
    return frozen_call(q, obs, mu_theta) / reward_scale


def td_targets(
    q_target: Any,
    rewards: th.Tensor,
    next_obs: th.Tensor,
    next_mu: th.Tensor,
    dones: th.Tensor,
    gamma: float,
    reward_scale: float,
) -> th.Tensor:
    """y = reward_scale · r + γ (1 − done) Q′(s′, μ_θ(s′)) (DDPG TD(0) target, no graph)."""
    with th.no_grad():
        return reward_scale * rewards + gamma * (1.0 - dones) * q_target(next_obs, next_mu)


# ---- the critic ------------------------------------------------------------------------------------
class BoxedActionQ(th.nn.Module):
    """Q(s, clip(a, low, high)): a Q network as a function of the action the env executes.
    ``clamp`` passes the gradient inside the box and none outside it."""

    def __init__(self, q: th.nn.Module, low: np.ndarray, high: np.ndarray) -> None:
        super().__init__()
        self.q = q
        self.register_buffer("low", th.as_tensor(np.asarray(low, dtype=np.float32)))
        self.register_buffer("high", th.as_tensor(np.asarray(high, dtype=np.float32)))

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return self.q(obs, th.clamp(actions, self.low, self.high))


class QPropCritic:
    """One seed's Q_w, its target network, optimiser and sampling RNG: what is saved and resumed,
    and its draws from a replay. ``QPropGroup`` does the TD fitting and the estimator's terms."""

    def __init__(
        self, config: QPropConfig, obs_dim: int, act_dim: int, gamma: float, seed: int, device: th.device | str = "cpu",
        action_bounds: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        self.config, self.gamma, self.device = config, float(gamma), th.device(device)
        self.q = make_network(obs_dim, act_dim, config.hidden_sizes, seed).to(self.device)
        self.q_target = copy.deepcopy(self.q)
        self.q_target.requires_grad_(False)
        unbounded = (np.full(act_dim, -np.inf), np.full(act_dim, np.inf))
        low, high = action_bounds if action_bounds is not None else unbounded
        # Q_w and Q′ as functions of the executed action (views over the same networks)
        self.boxed = BoxedActionQ(self.q, low, high).to(self.device)
        self.boxed_target = BoxedActionQ(self.q_target, low, high).to(self.device)
        self.optimizer = th.optim.Adam(self.q.parameters(), lr=config.critic_lr)
        self.rng = np.random.default_rng(seed)

    def sample(self, replay: ReplayBuffer, n: int) -> dict[str, th.Tensor]:
        steps = self.rng.integers(0, replay.size(), size=n)
        envs = self.rng.integers(0, replay.n_envs, size=n)
        done = replay.dones[steps, envs]
        if replay.handle_timeout_termination:
            done = done * (1.0 - replay.timeouts[steps, envs])  # a time-limit end is not terminal
        as_t = lambda x: th.as_tensor(np.asarray(x, dtype=np.float32), device=self.device).reshape(n, -1)  # noqa: E731
        return {
            "obs": as_t(replay.observations[steps, envs]),
            "actions": as_t(replay.actions[steps, envs]),
            "rewards": as_t(replay.rewards[steps, envs]).reshape(n),
            "next_obs": as_t(replay.next_observations[steps, envs]),
            "dones": as_t(done).reshape(n),
        }

    def state_dict(self) -> dict[str, Any]:
        return {
            "q": self.q.state_dict(),
            "q_target": self.q_target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.q.load_state_dict(state["q"])
        self.q_target.load_state_dict(state["q_target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.rng.bit_generator.state = state["rng"]


class QPropGroup(ActionDependentSeedGroup):
    """Q-Prop of K seeds (``QPropCritic`` and replay buffer each): every seed's Q_w, Q′ and Adam
    stacked; ``sync`` writes them back into the seeds' own critics."""

    name = "qprop"

    def __init__(self, critics: Sequence[QPropCritic], replays: Sequence[ReplayBuffer], policies: SeedPolicies,
                 baselines: Sequence[Baseline] = ()) -> None:
        super().__init__(critics[0].config, [c.config for c in critics], policies, baselines)
        self.critics, self.replays = list(critics), list(replays)
        self.q = StackedStateActionMLP([c.q for c in critics], self.device)
        self.q_target = StackedStateActionMLP([c.q_target for c in critics], self.device)
        self.q_target.flat.requires_grad_(False)
        self.adam = StackedAdam.resuming([self.q.flat], [c.optimizer for c in critics])
        self.low = critics[0].boxed.low.to(self.device)
        self.high = critics[0].boxed.high.to(self.device)
        self.gamma = critics[0].gamma
        self._eta: th.Tensor | None = None

    def boxed(self, net: StackedStateActionMLP, frozen: bool = False) -> Any:
        """Q(s, clip(a)) per seed (``BoxedActionQ``) as a function of (s, a)."""
        return lambda obs, actions: net(obs, th.clamp(actions, self.low, self.high), frozen=frozen)

    def fit(self) -> list[dict[str, float]]:
        """Every seed's TD(0) steps: its own draws from its own replay, one stacked step per step.
        The policy is fixed while the critic fits, so μ_θ(s′) is computed for all steps at once."""
        steps, b = self.config.critic_steps, self.config.critic_batch_size
        sizes = [float(r.size() * r.n_envs) for r in self.replays]
        if steps == 0 or self.replays[0].size() == 0:
            return [{"q_loss": float("nan"), "replay_size": s} for s in sizes]
        draws = [c.sample(r, steps * b) for c, r in zip(self.critics, self.replays, strict=True)]
        data = {key: th.stack([d[key] for d in draws]).to(self.device) for key in draws[0]}
        next_mu, _ = self.policies.distribution(data["next_obs"])
        scale, tau = self.config.reward_scale, self.config.tau
        target = self.boxed(self.q_target)
        losses = th.empty(steps, len(self.critics))
        for step in range(steps):
            sl = slice(step * b, (step + 1) * b)
            y = td_targets(target, data["rewards"][:, sl], data["next_obs"][:, sl], next_mu[:, sl],
                           data["dones"][:, sl], self.gamma, scale)
            actions = th.clamp(data["actions"][:, sl], self.low, self.high)  # Q(s, clip(a)), as ``boxed``
            loss, grad = self.q.mse_gradient(data["obs"][:, sl], actions, y)  # the TD loss's gradient by hand
            self.q.flat.grad = grad
            self.adam.step()
            self.q_target.soft_update_from(self.q, tau)
            losses[step] = loss.detach()
        # each seed's mean over its own contiguous column: a reduction across the seed axis would
        # sum in an order that depends on K
        per_seed = [float(losses[:, i].contiguous().mean()) for i in range(losses.shape[1])]
        return [{"q_loss": q, "replay_size": s} for q, s in zip(per_seed, sizes, strict=True)]

    def fit_before_update(self, rollouts: SeedRollouts) -> list[dict[str, float]]:
        for replay, rollout in zip(self.replays, rollouts, strict=True):
            feed_replay(replay, rollout)  # the fresh rollout, before Q_w fits (the harness's order)
        diagnostics = self.fit()
        obs, actions, adv = rollouts.observations, rollouts.actions, rollouts.critic_advantages
        mu, _ = self.policies.distribution(obs)
        cv, _ = taylor_control_variate(self.boxed(self.q, frozen=True), obs, actions, mu, self.config.reward_scale)
        eta = qprop_eta(adv, cv, self.config.eta)
        corrected = adv - eta * cv
        for i, d in enumerate(diagnostics):
            d["eta_mean"] = float(eta[i].mean())
            d.update(control_variate_stats(adv[i], cv[i], corrected[i], "cv"))
        self._eta = eta
        self.keep_advantages(corrected, rollouts)
        return diagnostics

    def policy_loss(self, mb: StackedMinibatch) -> th.Tensor:
        assert self._eta is not None
        eta = th.take_along_dim(self._eta, mb.indices, dim=1)
        frozen = self.boxed(self.q, frozen=True)
        analytic = (eta * qprop_analytic_term(frozen, mb.observations, mb.mean, self.config.reward_scale)).mean(dim=1)
        if self.config.analytic_scale == "std":
            analytic = analytic / harness_scales(mb)
        return mb.clipped_surrogate - analytic

    def sync(self) -> None:
        for i, c in enumerate(self.critics):
            self.q.write_to(i, c.q)
            self.q_target.write_to(i, c.q_target)
            self.adam.write_seed_state(i, c.optimizer)


@register_baseline("qprop")
class QPropBaseline(ActionDependentBaseline):
    """Q-Prop in the PPO harness (see the module docstring)."""

    summary = "Q-Prop (Gu et al. 2017): off-policy Q_w Taylor control variate, η ones|conservative|aggressive"
    Config = QPropConfig
    config: QPropConfig
    diagnostics: ClassVar[Mapping[str, str]] = {
        "q_loss": "Q_w TD loss",
        "eta_mean": "η mean",  # the share of samples whose control variate is used (conservative)
        "corr_adv_cv": "corr(Â, Ā)",
        "var_ratio": "Var(A)/Var(Â)",  # < 1: the control variate reduced the advantage's variance
    }

    def build(self, ctx: BaselineContext) -> None:
        self.replay = ReplayBuffer(
            self.config.buffer_size, ctx.observation_space, ctx.action_space, ctx.device, n_envs=ctx.n_envs
        )
        space = ctx.action_space  # a Box (checked by ``ActionDependentBaseline.setup``)
        self.critic = QPropCritic(self.config, self.obs_dim, self.act_dim, ctx.gamma, derive_seed(ctx.seed, "qprop"),
                                  ctx.device, action_bounds=(space.low.reshape(-1), space.high.reshape(-1)))

    @property
    def _eta(self) -> th.Tensor | None:
        """The K = 1 group's η (1, N) of this iteration (None before the first fit)."""
        return getattr(self._group, "_eta", None)

    def state_dict(self) -> dict[str, Any]:
        return {"critic": self.critic.state_dict(), "replay": replay_state(self.replay)}

    @classmethod
    def memory_per_seed(cls, config: Any, request: Any) -> int:  # request: base.MemoryRequest
        """The networks (``ActionDependentBaseline``) and the seed's own replay buffer."""
        return super().memory_per_seed(config, request) + replay_bytes(config.buffer_size, request)

    @classmethod
    def memory_per_process(cls, config: Any, request: Any) -> int:
        """Saving one seed at a time: its buffer copied (``replay_state``), serialised, archived."""
        return 3 * replay_bytes(config.buffer_size, request)

    @classmethod
    def seed_group(cls, baselines: Sequence[Baseline], policies: SeedPolicies) -> QPropGroup:
        """Every seed's Q_w, Q′ and Adam stacked (``QPropGroup``); replay buffers stay per seed."""
        mine = [b for b in baselines if isinstance(b, QPropBaseline)]
        return QPropGroup([b.critic for b in mine], [b.replay for b in mine], policies, mine)

    def restore(self, state: dict[str, Any]) -> None:
        """Q_w, Q′, the optimiser, the sampling RNG and the replay buffer."""
        self.critic.load_state_dict(state["critic"])
        load_replay_state(self.replay, state["replay"])
        self._group = None

    @classmethod
    def estimator_cases(cls, setting: EstimatorSetting) -> list[EstimatorCase]:
        """Q_w fitted on the separate sample and then frozen, with η = 1 (unbiased) and the default
        conservative η (an η chosen from the sampled action is outside (1)), and η = 1 with Q_w
        refitted on a replay holding the batch it corrects (the harness's order: the rollout is in
        the replay before ``fit_before_update``)."""
        replay = setting.fit_samples + setting.batch_size

        def case(name: str, unbiased: bool, status: str, steps: int, eta: EtaMode) -> EstimatorCase:
            return EstimatorCase(name, QPropConfig(eta=eta, critic_steps=steps, buffer_size=replay), unbiased, status,
                                 warm_config=QPropConfig(eta=eta, critic_steps=setting.fit_steps, buffer_size=replay),
                                 fits_on_batch=steps > 0)

        return [
            case("qprop", False, "η = 1[ÂĀ > 0] depends on the sampled action", 0, "conservative"),
            case("qprop-ones", True, "η = 1, Q_w fitted on other data", 0, "ones"),
            case("qprop-ones refit", False, "Q_w refitted on a replay that holds the batch", setting.batch_steps,
                 "ones"),
        ]
