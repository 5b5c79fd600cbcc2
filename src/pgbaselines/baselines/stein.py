"""``stein``: the Stein control variate φ(s, a) (Liu et al., ICLR 2018, "Action-dependent control
variates for policy optimization via Stein's identity").

For a Gaussian policy a = μ_θ(s) + σ_θ(s) ξ, ξ ~ N(0, I), Stein's identity
E_a[∇_θ log π(a|s) φ(s, a)] = E_ξ[∇_a φ(s, a) · ∂a/∂θ] makes

    ∇J = E[ ∇_θ log π(a|s) (Â − φ(s, a)) + ∇_a φ(s, a) · ∇_θ(μ_θ(s) + σ_θ(s) ξ) ]      (1)

unbiased for any φ that does not depend on the batch, with Â the critic's GAE advantage.

φ is a ``StateActionMLP`` (100×100 ReLU, action at the second layer), Adam 5e-4, fitted for
``phi_steps`` full-batch steps per iteration with one of two objectives:

- ``fitq``: mean (φ(s, a) − Â)², φ ≈ the advantage function;
- ``minvar``: the batch variance of the per-sample estimate (1) with respect to the Gaussian's
  parameters (μ, σ²) at each state. For N(μ, diag σ²) with ξ = (a − μ)/σ, in closed form::

      ∂ log π/∂μ  = ξ/σ                 ∂a/∂μ  = 1
      ∂ log π/∂σ² = (ξ² − 1)/(2σ²)      ∂a/∂σ² = ∂(μ + √σ² ξ)/∂σ² = ξ/(2σ)
      g_μ  = ξ/σ · (Â − φ(s, a)) + ∇_a φ(s, ã)
      g_σ² = (ξ² − 1)/(2σ²) · (Â − φ(s, a)) + ∇_a φ(s, ã) ⊙ ξ̃/(2σ)
      L_minvar = Σ_j [Var_i(g_μ,ij) + Var_i(g_σ²,ij)]     (batch variances over samples i)

  (element-wise per action dim j; ã = a, ξ̃ = ξ, or the extra sample ã = μ + σ ξ′). The
  θ-gradient is J_θᵀ (g_μ, g_σ²) per sample; like the paper we minimise the variance of the
  distribution-parameter part, which needs no per-sample θ-Jacobian. ∇_a φ enters the loss, so
  the fit differentiates through it (double backward).

Toggles from Tucker et al. 2018 ("The Mirage of Action-Dependent Baselines"):
``unbiased`` fits φ after the policy update (``fit_after_update``) and corrects each batch with
the φ fitted on the previous one (fitting on the batch it corrects makes φ depend on the
sampled actions and (1) biased); ``extra_sample`` evaluates the ∇_a φ term at a fresh
a′ ~ π(·|s) (fixed per iteration) instead of the batch action; ``state_only`` makes φ = φ(s),
a state-dependent baseline (the ∇_a φ term vanishes).

Target units (``target_scale``): the advantages of a sparse-reward task shrink by two orders of
magnitude over training (QuadTrap: std ≈ 100 early, ≈ 3–20 once the policy is consistent).
``"batch"`` (default) is what the authors' code does (it standardises each batch's advantages,
then fits φ to them): φ is fitted to Â/s_b, s_b the std of the Â of the batch it is fitted on,
and s_b is stored with φ: the control variate is s_b φ(s, a), in both halves of (1), until the
next fit (the authors also subtract the batch mean: a constant, which PPO's normalisation
removes anyway). With ``unbiased`` the batch being corrected is not the one φ and s_b come from,
so s_b φ is a function of (s, a) alone and (1) holds; scaling by the corrected batch's own std
instead would make the control variate depend on every sampled action of that batch (the
sample's own included) and (1) biased. A φ warm-started across iterations carries its shape, not
its scale, from one batch to the next. ``"popart"`` fits raw Â through a Pop-Art output map,
which keeps φ in raw units: with ``unbiased`` a φ shaped by early, large advantages then
overcorrects late, small ones until its fits catch up. ``"raw"`` fits raw Â.
``phi_scale_version`` names the stored-scale rule in the trial digests of the configs it changes
(``unbiased`` with ``"batch"``); it is left out of every other config's digest, whose numbers it
does not change.

Bias: ``unbiased`` (with any ``target_scale``) is unbiased by (1) — beyond what PPO does to every
estimator alike (clipping, the minibatch normalisation). The default is biased in two ways, both
because φ is fitted on the batch it corrects: φ's weights depend on that batch's actions (Tucker
et al.), and with ``"batch"`` so does its scale s_b, the std of that batch's Â.
``pgbaselines check-estimators`` measures both.

Loss forms (per minibatch; A = Â − φ(s, a) is what ``advantages`` returns):

- ``clipped`` (default): PPO's clipped surrogate on A (normalised by the harness) minus the
  reparameterised term mean φ(s, μ_θ(s) + σ_θ(s) ξ_old)/std_mb with φ frozen, ξ_old =
  (a − μ_old)/σ_old from the unclipped buffer action and the pre-update policy. Its θ-gradient
  is the second half of (1). std_mb = ``raw_advantages.std() + 1e-8`` is the std the harness
  divides A by (SB3's per-minibatch normalisation): dividing the reparameterised term by the
  same number keeps the two halves of (1) in proportion (mean subtraction is a constant
  baseline and needs no counterpart).
- ``reference``: the linear form of the authors' code (built on a KL-penalty PPO):
  −mean(ratio · A_norm) − mean φ(s, μ_θ + σ_θ ξ_old)/std_mb + kl_coef · mean KL(π_old ‖ π_θ).

Written once, for K seeds (``SteinGroup``): every seed's φ and its Adam stacked
(``_stacked``, ``pgbaselines.nn``), one fitting step and one frozen φ term per call for all the
seeds of a vectorised cell; a seed alone (the sb3 harness) runs the same group with K = 1.

Steps: the paper fitted φ for 500 steps per iteration; ``phi_steps = 80`` (φ warm-started across
iterations) keeps an iteration within 1.5× a ``vpi`` iteration (``pgbaselines perf baselines``
measures it).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import torch as th

from pgbaselines.baselines._action_dependent import (
    ActionDependentBaseline,
    ActionDependentSeedGroup,
    harness_scales,
)
from pgbaselines.baselines._nets import (
    control_variate_stats,
    derive_seed,
    frozen_call,
    gaussian_kl,
    make_network,
    target_std,
)
from pgbaselines.baselines._stacked import StackedStateActionMLP
from pgbaselines.baselines.base import Baseline, BaselineContext, SeedPolicies, SeedRollouts, StackedMinibatch
from pgbaselines.baselines.estimators import EstimatorCase, EstimatorSetting
from pgbaselines.baselines.registry import register_baseline
from pgbaselines.core.config_tools import doc_field
from pgbaselines.nn.optim import StackedAdam


@dataclass(frozen=True)
class SteinConfig:
    """Knobs of the Stein control variate (see the module docstring for the equations)."""

    objective: Literal["fitq", "minvar"] = doc_field("fitq", "fit φ to Â (MSE) or minimise the estimator's variance")
    phi_steps: int = doc_field(80, "full-batch Adam steps per iteration (paper: 500; 80 keeps cost ≤ 1.5× vpi)")
    phi_lr: float = doc_field(5e-4, "Adam learning rate of φ (paper)")
    hidden_sizes: tuple[int, int] = doc_field((100, 100), "φ's two ReLU layers (paper)")
    target_scale: Literal["batch", "popart", "raw"] = doc_field(
        "batch", "units φ is fitted in: the batch's standardised Â, scaled back by the std of the batch φ was "
        "fitted on (authors' code) | raw Â through a Pop-Art output map | raw Â (module docstring)")
    unbiased: bool = doc_field(False, "fit after the update, correct with the previous φ (Tucker et al.)")
    extra_sample: bool = doc_field(False, "∇_a φ at a fresh a′ ~ π(·|s) instead of the batch action")
    state_only: bool = doc_field(False, "φ(s): a state-dependent baseline")
    loss_form: Literal["clipped", "reference"] = doc_field("clipped", "PPO's clipped surrogate or the authors' KL form")
    kl_coef: float = doc_field(1.0, "KL(π_old ‖ π_θ) coefficient of the ``reference`` loss form")
    phi_scale_version: int = doc_field(
        2, "rule of φ's scale (module docstring): 2 = the std of the Â φ was fitted to, stored with φ; "
        "the only value (it marks the change in digests)",
        omit_if=lambda c: not (c.unbiased and c.target_scale == "batch"))

    def __post_init__(self) -> None:
        if self.phi_steps < 0:
            raise ValueError(f"phi_steps must be >= 0, got {self.phi_steps}")
        if not self.phi_lr > 0:
            raise ValueError(f"phi_lr must be > 0, got {self.phi_lr}")
        if self.kl_coef < 0:
            raise ValueError(f"kl_coef must be >= 0, got {self.kl_coef}")
        if self.target_scale not in ("batch", "popart", "raw"):
            raise ValueError(f"target_scale must be 'batch', 'popart' or 'raw', got {self.target_scale!r}")
        if min(self.hidden_sizes) < 1:
            raise ValueError(f"hidden_sizes must be positive, got {self.hidden_sizes}")
        if self.phi_scale_version != 2:
            raise ValueError(f"phi_scale_version must be 2 (the only rule), got {self.phi_scale_version}")


# ---- the estimator's terms as pure functions ------------------------------------------------------
def stein_reparam_term(phi: Any, obs: th.Tensor, mu: th.Tensor, sigma: th.Tensor, xi: th.Tensor) -> th.Tensor:
    """φ(s, μ_θ(s) + σ_θ(s) ξ) per sample with φ frozen. Its θ-gradient is
    ∇_a φ(s, a) · ∇_θ(μ_θ + σ_θ ξ): the second term of (1); ξ is held fixed. ``phi``: a
    module, or a stacked network's ``frozen``."""
    return frozen_call(phi, obs, mu + sigma * xi)


def stein_sample_gradients(
    adv: th.Tensor,
    phi_sa: th.Tensor,
    grad_phi: th.Tensor,
    xi: th.Tensor,
    xi_grad: th.Tensor,
    sigma: th.Tensor,
) -> tuple[th.Tensor, th.Tensor]:
    """Per-sample estimate (1) with respect to (μ, σ²) of a diagonal Gaussian, (…, N, d) each:
    g_μ = ξ/σ (Â − φ) + ∇_a φ,  g_σ² = (ξ² − 1)/(2σ²) (Â − φ) + ∇_a φ ⊙ ξ̃/(2σ).
    ``xi`` is the batch action's noise, ``xi_grad`` (ξ̃) the one ∇_a φ was evaluated at."""
    residual = (adv - phi_sa).unsqueeze(-1)
    g_mu = xi / sigma * residual + grad_phi
    g_var = (xi**2 - 1.0) / (2.0 * sigma**2) * residual + grad_phi * xi_grad / (2.0 * sigma)
    return g_mu, g_var


def minvar_objective(g_mu: th.Tensor, g_var: th.Tensor) -> th.Tensor:
    """Σ_j batch variance of g_μ,j and g_σ²,j (population variance over the samples, the
    second-to-last axis): a number for (N, d), one per seed for (K, N, d)."""
    return (g_mu.var(dim=-2, unbiased=False).sum(dim=-1)
            + g_var.var(dim=-2, unbiased=False).sum(dim=-1))


@dataclass
class SteinBatch:
    """One batch of K seeds in flat order, (K, N, …): s, a (unclipped), Â, the pre-update
    (μ, σ), ξ = (a − μ)/σ, ξ̃, the noise of the ∇_a φ term (ξ, or a fresh ξ′ with
    ``extra_sample``), and per seed (K,) s, the factor from Â's units to φ's targets on this
    batch (``target_scale``; a fit stores it with φ)."""

    obs: th.Tensor
    actions: th.Tensor
    adv: th.Tensor
    mu: th.Tensor
    sigma: th.Tensor
    xi: th.Tensor
    xi_grad: th.Tensor
    scale: th.Tensor

    def in_phi_units(self) -> SteinBatch:
        """This batch with Â replaced by Â/s, the targets φ is fitted to."""
        return dataclasses.replace(self, adv=self.adv / self.scale.unsqueeze(1))

    @property
    def actions_grad(self) -> th.Tensor:
        """ã = μ + σ ξ̃, where ∇_a φ is evaluated."""
        return self.mu + self.sigma * self.xi_grad


class SteinControlVariate:
    """One seed's φ, its Adam optimiser, its ξ′ generator and the stored scale s: what is saved
    and resumed. ``SteinGroup`` does the fitting and the estimator's terms."""

    def __init__(self, config: SteinConfig, obs_dim: int, act_dim: int, seed: int, device: th.device | str = "cpu"):
        self.config = config
        self.device = th.device(device)
        self.phi = make_network(obs_dim, 0 if config.state_only else act_dim, config.hidden_sizes, seed).to(self.device)
        self.optimizer = th.optim.Adam(self.phi.parameters(), lr=config.phi_lr)
        self.generator = th.Generator(device="cpu").manual_seed(seed + 1)
        # φ's units → Â's: the s of the batch φ was last fitted on (1 before the first fit), so
        # the control variate s φ(s, a) never depends on the batch it corrects
        self.scale = 1.0

    def state_dict(self) -> dict[str, Any]:
        return {
            "phi": self.phi.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "scale": self.scale,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.phi.load_state_dict(state["phi"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        self.scale = float(state.get("scale", 1.0))  # absent from states saved before it was stored


class SteinGroup(ActionDependentSeedGroup):
    """The Stein control variate of K seeds (``SteinControlVariate`` each): every seed's φ and
    its Adam stacked, in batched matmuls; ``sync`` writes them back into the seeds' own."""

    name = "stein"

    def __init__(self, cvs: Sequence[SteinControlVariate], policies: SeedPolicies | None = None,
                 baselines: Sequence[Baseline] = ()) -> None:
        """``policies``: the seeds' current policies (``fit_before_update`` needs them; the
        batch-level methods take μ, σ given)."""
        super().__init__(cvs[0].config, [cv.config for cv in cvs], policies, baselines)
        self.cvs = list(cvs)
        if policies is None:
            self.device = self.cvs[0].device
        self.phi = StackedStateActionMLP([cv.phi for cv in self.cvs], self.device)
        self.adam = StackedAdam.resuming([self.phi.flat], [cv.optimizer for cv in self.cvs])
        self.scale = th.tensor([cv.scale for cv in self.cvs], dtype=th.float32, device=self.device)
        self._batch: SteinBatch | None = None

    # ---- φ on one batch --------------------------------------------------------------------------
    def batch(self, obs: th.Tensor, actions: th.Tensor, adv: th.Tensor, mu: th.Tensor, sigma: th.Tensor) -> SteinBatch:
        """The ``SteinBatch`` of (K, N, …) samples whose pre-update policies are (μ (K, N, d),
        σ (K, d) or (K, N, d)); ξ′ from each seed's own generator."""
        mu, sigma = mu.detach(), sigma.detach()
        sigma = (sigma.unsqueeze(1) if sigma.dim() == 2 else sigma).expand_as(mu)
        xi = (actions - mu) / sigma
        if self.config.extra_sample:
            noise = [th.randn(mu.shape[1:], generator=cv.generator) for cv in self.cvs]
            xi_grad = th.stack(noise).to(self.device)
        else:
            xi_grad = xi
        adv = adv.detach()
        scale = th.ones(adv.shape[0], device=self.device)
        if self.config.target_scale == "batch" and adv.shape[1] > 1:
            scale = target_std(adv, dim=1)
        return SteinBatch(obs, actions, adv, mu, sigma, xi, xi_grad, scale)

    def objective(self, b: SteinBatch, create_graph: bool = True) -> th.Tensor:
        """Each seed's fitting loss (K,): fitq MSE or the minvar variance (``minvar_objective``)."""
        if self.config.objective == "fitq":
            return ((self.phi(b.obs, b.actions if self.phi.act_dim else None) - b.adv) ** 2).mean(dim=1)
        at = b.actions_grad if self.config.extra_sample else b.actions
        with th.enable_grad():
            a = at.detach().requires_grad_(True)
            phi_at = self.phi(b.obs, a if self.phi.act_dim else None)
            if self.phi.act_dim:
                (grad_phi,) = th.autograd.grad(phi_at.sum(), a, create_graph=create_graph)
            else:
                grad_phi = th.zeros_like(b.mu)
        phi_sa = self.phi(b.obs, b.actions) if self.config.extra_sample and self.phi.act_dim else phi_at
        return minvar_objective(*stein_sample_gradients(b.adv, phi_sa, grad_phi, b.xi, b.xi_grad, b.sigma))

    def fit(self, batch: SteinBatch, steps: int | None = None) -> list[dict[str, float]]:
        """``steps`` (default ``phi_steps``) full-batch Adam steps on ``batch``, every seed at once."""
        steps = self.config.phi_steps if steps is None else steps
        if self.config.target_scale == "popart" and batch.adv.shape[1] > 1:
            self.phi.set_output_stats(batch.adv.mean(dim=1), batch.adv.std(dim=1))
        self.scale = batch.scale.clone()
        b = batch.in_phi_units()
        before = None
        for step in range(steps):
            # autograd, not ``mse_gradient``: on the full batch (K × 1024 samples) the fit is the
            # matmuls' own work, and the hand-written backward measured twice autograd's CPU time
            losses = self.objective(b)
            self.adam.zero_grad()
            losses.sum().backward()
            self.adam.step()
            if step == 0:
                before = losses.detach().clone()
        after = self.objective(b, create_graph=False).detach()
        before = after if before is None else before
        return [{"phi_loss_before": float(x), "phi_loss_after": float(y)}
                for x, y in zip(before.tolist(), after.tolist(), strict=True)]

    def output_scale(self, b: SteinBatch) -> th.Tensor:
        """(K, 1): each seed's factor from φ's output to Â's units on ``b``, the stored s of its
        own fit (never the corrected batch's: the control variate stays a function of (s, a))."""
        return self.scale.unsqueeze(1)

    def values(self, b: SteinBatch) -> th.Tensor:
        """φ(s, a) in Â's units (s φ), (K, N)."""
        with th.no_grad():
            return self.output_scale(b) * self.phi(b.obs, b.actions if self.phi.act_dim else None)

    def corrected(self, b: SteinBatch) -> tuple[th.Tensor, th.Tensor]:
        """(Â − φ(s, a), φ(s, a)) with the current φ, in Â's units, (K, N) each."""
        phi_sa = self.values(b)
        return b.adv - phi_sa, phi_sa

    def reparam_term(self, obs: th.Tensor, mu: th.Tensor, sigma: th.Tensor, xi: th.Tensor, b: SteinBatch) -> th.Tensor:
        """Per sample (K, B) frozen φ(s, μ_θ + σ_θ ξ) in Â's units on ``b`` (the batch being
        corrected: the same factor as its Â − φ); zeros for a state-only φ (no ∇_a φ term)."""
        if self.config.state_only:
            return th.zeros(mu.shape[:2], device=mu.device)
        return self.output_scale(b) * stein_reparam_term(self.phi.frozen, obs, mu, sigma, xi)

    # ---- the hooks -------------------------------------------------------------------------------
    def fit_before_update(self, rollouts: SeedRollouts) -> list[dict[str, float]]:
        assert self.policies is not None
        obs = rollouts.observations
        batch = self.batch(obs, rollouts.actions, rollouts.critic_advantages, *self.policies.distribution(obs))
        diagnostics = [{} for _ in rollouts] if self.config.unbiased else self.fit(batch)
        corrected, phi_sa = self.corrected(batch)
        for i, d in enumerate(diagnostics):
            d.update(control_variate_stats(batch.adv[i], phi_sa[i], corrected[i], "phi"))
        self._batch = batch
        self.keep_advantages(corrected, rollouts)
        return diagnostics

    def policy_loss(self, mb: StackedMinibatch) -> th.Tensor:
        assert self._batch is not None
        b = self._batch
        sigma = mb.sigma()
        at = lambda t: th.take_along_dim(t, mb.indices.unsqueeze(-1), dim=1)  # noqa: E731
        reparam = self.reparam_term(mb.observations, mb.mean, sigma, at(b.xi_grad), b).mean(dim=1)
        reparam = reparam / harness_scales(mb)
        if self.config.loss_form == "clipped":
            return mb.clipped_surrogate - reparam
        kl = gaussian_kl(at(b.mu), at(b.sigma), mb.mean, sigma).mean(dim=1)
        return -(mb.ratio * mb.advantages).mean(dim=1) - reparam + self.config.kl_coef * kl

    def fit_after_update(self, rollouts: SeedRollouts) -> list[dict[str, float]]:
        if not self.config.unbiased or self._batch is None:
            return [{} for _ in rollouts]
        return self.fit(self._batch)

    def sync(self) -> None:
        for i, cv in enumerate(self.cvs):
            self.phi.write_to(i, cv.phi)
            self.adam.write_seed_state(i, cv.optimizer)
            cv.scale = float(self.scale[i])


@register_baseline("stein")
class SteinBaseline(ActionDependentBaseline):
    """The Stein control variate in the PPO harness (see the module docstring)."""

    summary = "Stein control variate φ(s,a) (Liu et al. 2018), fitq|minvar, Tucker et al. toggles"
    Config = SteinConfig
    config: SteinConfig
    diagnostics: ClassVar[Mapping[str, str]] = {
        "phi_loss_after": "φ loss",  # the fitting objective after this iteration's steps
        "corr_adv_phi": "corr(Â, φ)",
        "var_ratio": "Var(A)/Var(Â)",  # < 1: the control variate reduced the advantage's variance
    }

    def build(self, ctx: BaselineContext) -> None:
        self.cv = SteinControlVariate(self.config, self.obs_dim, self.act_dim, derive_seed(ctx.seed, "stein"),
                                      ctx.device)

    @property
    def _batch(self) -> SteinBatch | None:
        """The K = 1 group's batch of this iteration (None before the first fit)."""
        return getattr(self._group, "_batch", None)

    def state_dict(self) -> dict[str, Any]:
        return self.cv.state_dict()

    @classmethod
    def seed_group(cls, baselines: Sequence[Baseline], policies: SeedPolicies) -> SteinGroup:
        """Every seed's φ stacked (``SteinGroup``)."""
        mine = [b for b in baselines if isinstance(b, SteinBaseline)]
        return SteinGroup([b.cv for b in mine], policies, mine)

    def restore(self, state: dict[str, Any]) -> None:
        """φ, its optimiser, the ξ′ generator and the stored scale."""
        self.cv.load_state_dict(state)
        self._group = None

    @classmethod
    def estimator_cases(cls, setting: EstimatorSetting) -> list[EstimatorCase]:
        """The default (fitted on the batch it corrects: biased) and ``unbiased`` with each
        objective and unit (unbiased by (1)). ``extra_sample`` is left out: every batch restarts
        from the warm-up state, generator included, so each batch would draw the same ξ′."""

        def case(name: str, documented: bool, status: str, **knobs: Any) -> EstimatorCase:
            return EstimatorCase(name, SteinConfig(phi_steps=setting.batch_steps, **knobs), documented, status,
                                 warm_config=SteinConfig(phi_steps=setting.fit_steps, **knobs),
                                 fits_on_batch=not knobs.get("unbiased", False))

        previous = "φ and its scale from another batch"
        return [
            case("stein", False, "φ and its scale fitted on the batch they correct"),
            case("stein-unbiased", True, previous, unbiased=True),
            case("stein-unbiased minvar", True, previous, unbiased=True, objective="minvar"),
            case("stein-unbiased popart", True, previous, unbiased=True, target_scale="popart"),
        ]
