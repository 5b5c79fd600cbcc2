"""K actor-critics of SB3's ``MlpPolicy`` shape, their parameters stacked on a leading seed axis.

Every parameter keeps the name and layout of SB3's ``ActorCriticPolicy.named_parameters()``
(``mlp_extractor.policy_net.0.weight`` … ``log_std``), stacked to (K, *shape), so a seed's
weights move to and from its SB3 policy by position (``write_to``); all of them are views into one
(K, P) leaf (``pgbaselines.nn.stacked.FlatParameters``). Two forwards:

- ``forward`` (torch, differentiable): batched matmuls over the seed axis
  (``pgbaselines.nn.stacked.stacked_linear``), used by the PPO update; inputs (K, B, obs_dim);
- ``act`` / ``values_np`` (numpy, float32): the rollout's per-step forward, cheaper than torch's
  dispatch at batch sizes of a few rows (one ``matmul`` over the stack per layer).

Observation normalisation (``NormalizedObservations`` of the harness) is kept per seed: running
mean, variance and count, updated per seed with SB3's ``RunningMeanStd`` arithmetic.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.running_mean_std import RunningMeanStd

from pgbaselines.harness.obs_norm import NormalizedObservations
from pgbaselines.nn.stacked import FlatParameters, stacked_linear

_LAYER = re.compile(r"^mlp_extractor\.(policy_net|value_net)\.(\d+)\.weight$")
LOG_SQRT_2PI = math.log(math.sqrt(2.0 * math.pi))  # torch Normal.log_prob's constant


class _NumpyTanh(th.autograd.Function):
    """tanh through NumPy's vectorised kernel, backward 1 − tanh² (``tanh_backward``, torch's own
    formula): torch's CPU tanh of the update's (K, batch, 64) activations is several times slower
    than NumPy's (max difference 6e-8); ``pgbaselines perf engine`` measures what it saves."""

    @staticmethod
    def forward(ctx: Any, x: th.Tensor) -> th.Tensor:
        y = th.from_numpy(np.tanh(x.detach().numpy()))
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx: Any, grad: th.Tensor) -> th.Tensor:
        (y,) = ctx.saved_tensors
        return th.ops.aten.tanh_backward(grad, y)


def fast_tanh(x: th.Tensor) -> th.Tensor:
    """``torch.tanh``, through NumPy for CPU tensors (``_NumpyTanh``)."""
    if x.device.type == "cpu" and x.dtype in (th.float32, th.float64):
        return _NumpyTanh.apply(x)
    return th.tanh(x)


def _linear_layers(names: Sequence[str], branch: str) -> list[str]:
    """Prefixes of one MLP branch's linear layers, in order (``mlp_extractor.policy_net.0`` …)."""
    found = sorted((int(m.group(2)), n.removesuffix(".weight")) for n in names if (m := _LAYER.match(n))
                   and m.group(1) == branch)
    return [prefix for _, prefix in found]


class StackedActorCritic(FlatParameters):
    """K copies of one SB3 ``ActorCriticPolicy`` (MLP extractor, Gaussian head, state-independent
    log-std), trained together: ``flat`` and its views (``FlatParameters``) under SB3's parameter
    names (``named_views``), and each seed's observation statistics."""

    def __init__(self, policies: Sequence[Any], activation: str, device: th.device | str = "cpu") -> None:
        super().__init__(policies, device)
        self.pi_layers = _linear_layers(self.names, "policy_net")
        self.vf_layers = _linear_layers(self.names, "value_net")
        self.activation = {"tanh": (fast_tanh, np.tanh), "relu": (th.relu, lambda x: np.maximum(x, 0))}[activation]
        self._observation_statistics(policies)
        self.refresh_numpy()

    def _observation_statistics(self, policies: Sequence[Any]) -> None:
        """Each seed's running mean, variance and count of its ``NormalizedObservations`` (the
        identity statistics if the policies do not normalise), and the clip and epsilon they share."""
        norm = [m for m in policies[0].modules() if isinstance(m, NormalizedObservations)]
        self.normalize = bool(norm)
        self.obs_clip = float(norm[0].clip) if norm else 0.0
        self.obs_eps = float(norm[0].epsilon) if norm else 0.0
        obs_dim = self.shapes[self.names.index(f"{self.pi_layers[0]}.weight")][-1]
        self.obs_mean = np.zeros((self.k, obs_dim))
        self.obs_var = np.ones((self.k, obs_dim))
        self.obs_count = np.full(self.k, 1e-4)
        if self.normalize:
            for i, policy in enumerate(policies):
                extractor = next(m for m in policy.modules() if isinstance(m, NormalizedObservations))
                self.obs_mean[i] = extractor.mean.numpy()
                self.obs_var[i] = extractor.var.numpy()
                self.obs_count[i] = float(extractor.count)

    # ---- the parameters ------------------------------------------------------------------------
    def actor_mask(self) -> th.Tensor:
        """(P,) bool: the columns of ``flat`` that the actor loss reaches."""
        mask = th.zeros(self.flat.shape[1], dtype=th.bool)
        for name in self.actor_names:
            mask[self.columns[name]] = True
        return mask

    @property
    def actor_names(self) -> list[str]:
        """The parameters the actor loss reaches (not the critic branch or head), as the harness's
        ``_actor_params``."""
        critic = ("value_net.", "mlp_extractor.value_net.", "vf_features_extractor.")
        return [n for n in self.names if not n.startswith(critic)]

    def write_to(self, seed_index: int, policy: Any) -> None:
        """Copy seed ``seed_index``'s weights and observation statistics into an SB3 policy."""
        self.write_row(seed_index, policy)
        for module in policy.modules():
            if isinstance(module, NormalizedObservations):
                module.mean.copy_(th.as_tensor(self.obs_mean[seed_index]))
                module.var.copy_(th.as_tensor(self.obs_var[seed_index]))
                module.count.fill_(float(self.obs_count[seed_index]))

    def neutralise(self, seed_index: int) -> None:
        """A failed seed's weights set to zeros and its observation statistics to the identity,
        so that its rows of every later forward are finite (its env copies keep stepping with
        actions inside the bounds; nothing reads what they produce). Its Adam state is untouched."""
        with th.no_grad():
            self.flat[seed_index] = 0.0
        self.obs_mean[seed_index], self.obs_var[seed_index], self.obs_count[seed_index] = 0.0, 1.0, 1e-4
        self.refresh_numpy()

    # ---- observation statistics ----------------------------------------------------------------
    def update_observation_statistics(self, observations: np.ndarray, seeds: Sequence[int] | None = None) -> None:
        """Fold each seed's rollout observations (K, N, obs_dim) into its statistics, with SB3's
        ``RunningMeanStd`` (the harness's update after the epochs), seed by seed (those of
        ``seeds`` only, if given)."""
        if not self.normalize:
            return
        for i in range(self.k) if seeds is None else seeds:
            rms = RunningMeanStd(shape=self.obs_mean.shape[1:])
            rms.mean, rms.var, rms.count = self.obs_mean[i].copy(), self.obs_var[i].copy(), float(self.obs_count[i])
            rms.update(np.asarray(observations[i], dtype=np.float64).reshape(-1, self.obs_mean.shape[1]))
            self.obs_mean[i], self.obs_var[i], self.obs_count[i] = rms.mean, rms.var, rms.count
        self._norm_np = None

    # ---- torch forward (the update) ------------------------------------------------------------
    def features(self, obs: th.Tensor) -> th.Tensor:
        """The policy's input (K, B, obs_dim): normalised and clipped observations, or the raw ones."""
        if not self.normalize:
            return obs
        mean = th.as_tensor(self.obs_mean, device=obs.device).to(obs.dtype).unsqueeze(1)
        var = th.as_tensor(self.obs_var, device=obs.device).to(obs.dtype).unsqueeze(1)
        return th.clamp((obs - mean) / th.sqrt(var + self.obs_eps), -self.obs_clip, self.obs_clip)

    def _mlp(self, params: dict[str, th.Tensor], x: th.Tensor, layers: list[str]) -> th.Tensor:
        act = self.activation[0]
        for prefix in layers:
            x = act(self._linear(params, x, prefix))
        return x

    @staticmethod
    def _linear(params: dict[str, th.Tensor], x: th.Tensor, prefix: str) -> th.Tensor:
        return stacked_linear(x, params[f"{prefix}.weight"], params[f"{prefix}.bias"])

    def forward(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """(mean actions (K, B, act_dim), values (K, B), log-std (K, act_dim)) for obs (K, B, obs_dim)."""
        return self.forward_features(self.features(obs))

    def policy_features(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The Gaussian head alone, (mean actions (K, B, act_dim), log-std (K, act_dim)), for
        already normalised observations: ``forward_features`` without the critic branch (the
        same operations on the policy branch, so the same numbers)."""
        params = self.named_views()
        return self._linear(params, self._mlp(params, features, self.pi_layers), "action_net"), params["log_std"]

    def forward_features(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """``forward`` from already normalised observations (``features``)."""
        params = self.named_views()
        mean = self._linear(params, self._mlp(params, features, self.pi_layers), "action_net")
        values = self._linear(params, self._mlp(params, features, self.vf_layers), "value_net").squeeze(-1)
        return mean, values, params["log_std"]

    # ---- numpy forward (the rollout) -----------------------------------------------------------
    def refresh_numpy(self) -> None:
        """Take float32 numpy copies of the weights (transposed for ``x @ W``); call after an update."""
        flat = self.flat.detach().cpu().numpy().copy()
        self._np = {name: flat[:, self.columns[name]].reshape(self.k, *shape)
                    for name, shape in zip(self.names, self.shapes, strict=True)}
        self._np_t = {name: np.ascontiguousarray(a.transpose(0, 2, 1)) for name, a in self._np.items() if a.ndim == 3}
        self._norm_np = None

    def _features_np(self, obs: np.ndarray) -> np.ndarray:
        if not self.normalize:
            return obs
        if self._norm_np is None:
            mean = self.obs_mean.astype(np.float32)[:, None, :]
            scale = np.sqrt(self.obs_var.astype(np.float32) + np.float32(self.obs_eps))[:, None, :]
            self._norm_np = (mean, scale)
        mean, scale = self._norm_np
        return np.clip((obs - mean) / scale, -self.obs_clip, self.obs_clip)

    def _linear_np(self, x: np.ndarray, prefix: str) -> np.ndarray:
        return np.matmul(x, self._np_t[f"{prefix}.weight"]) + self._np[f"{prefix}.bias"][:, None, :]

    def _mlp_np(self, x: np.ndarray, layers: list[str]) -> np.ndarray:
        act = self.activation[1]
        for prefix in layers:
            x = act(self._linear_np(x, prefix))
        return x

    def mean_np(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic actions (K, B, act_dim) for obs (K, B, obs_dim) float32."""
        return self._linear_np(self._mlp_np(self._features_np(obs), self.pi_layers), "action_net")

    def values_np(self, obs: np.ndarray) -> np.ndarray:
        """V^π (K, B) for obs (K, B, obs_dim) float32."""
        features = self._features_np(obs)
        return self._linear_np(self._mlp_np(features, self.vf_layers), "value_net")[..., 0]

    def act(self, obs: np.ndarray, noise: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(actions, values, log-probabilities) of one rollout step: a = μ + σ ε for the given
        standard-normal ``noise`` (K, B, act_dim), as SB3's ``DiagGaussianDistribution.sample``."""
        features = self._features_np(obs)
        mean = self._linear_np(self._mlp_np(features, self.pi_layers), "action_net")
        values = self._linear_np(self._mlp_np(features, self.vf_layers), "value_net")[..., 0]
        log_std = self._np["log_std"][:, None, :]
        std = np.exp(log_std)
        actions = mean + std * noise
        # torch Normal.log_prob: −(a − μ)² / (2σ²) − log σ − log √(2π), summed over action dims
        log_prob = (-((actions - mean) ** 2) / (2.0 * std**2) - log_std - np.float32(LOG_SQRT_2PI)).sum(-1)
        return actions.astype(np.float32), values.astype(np.float32), log_prob.astype(np.float32)
