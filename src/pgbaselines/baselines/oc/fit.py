"""Fit the continuous V_oc(x) on the dataset D (paper §III-C: "employ any regression model").

A small tanh MLP on normalised inputs and targets (Adam, early stopping on a validation split
made *by trajectory*, so validation states come from unseen starts). Inputs (``FitConfig.inputs``):

- ``"oc_state"`` (paper text, default): the OC state x extracted from the observation by the
  TaskSpec indices; periodic components (θ) enter as (sin, cos).
- ``"full_observation"`` (the authors' public code): the whole RL observation, with the lidar /
  rangefinder rays recomputed at x by ``pgbaselines.envs.geometry`` (the envs' own ray caster,
  ray k at ``TaskSpec.ray_angles``: sign·heading + 2πk/n); RL components that the
  OC state lacks (the car's v, ω) are 0.

Two parts besides the network (``FitConfig``):

- the *terminal head* (``terminal_head``): at a state whose position lies in a goal, collision
  (obstacle plus the env's collision margin, map margin) or trap region, V_oc = r(x), the
  TaskSpec's own reward rule (``classify``) — the paper's Fig. 4 "square concaves" at the
  obstacles, exact, while the network fits the free space. Terminal-region samples of the
  dataset enter the network's loss with weight ``terminal_weight`` (default 0: with any weight
  the network pulls the free states next to a region toward its −400, see ``FitConfig``).
- the *doom head* (``doom_head``): at a state from which a crash is certain under the robot's
  limits (``doom.py``: a reachability test that certifies doom, never escape), V_oc = the crash's
  discounted reward (γ^n r_collision, n OC steps to the latest impact), wherever the network
  stands there; the network never saw such states (they are no MPC solution).
- the *support clip* (``clip_to_support``): every non-position, non-angle component is clipped
  to its range over the dataset's states before the network sees it, so that beyond the data
  (a speed or spin no solved trajectory had) V_oc keeps its value at the support's edge and
  cannot rise without bound (``acceptance.py`` checks it on a probe set).

``ValueFunction`` is plain numpy in and out and carries its weights, normalisers and support, so
a saved baseline reloads without re-solving; the terminal head needs the TaskSpec attached
(``attach_task``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from pgbaselines.baselines.oc.config import FitConfig
from pgbaselines.baselines.oc.dataset import FAILED, TERMINAL, Dataset
from pgbaselines.baselines.oc.doom import DoomTest
from pgbaselines.envs.task_spec import OUTCOME_NONE, TaskSpec


@dataclass(frozen=True)
class Features:
    """How network inputs are made from observations (and from OC states)."""

    mode: str  # "oc_state" | "full_observation"
    obs_indices: tuple[int, ...]  # observation index of each OC component
    angle_mask: tuple[bool, ...]  # per OC component (oc_state) / per obs component (full)
    obs_size: int

    def from_observations(self, obs: np.ndarray) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float64)
        x = o[..., list(self.obs_indices)] if self.mode == "oc_state" else o
        return _angles_to_sincos(x, self.angle_mask)


def _angles_to_sincos(x: np.ndarray, mask: tuple[bool, ...]) -> np.ndarray:
    cols = []
    for i, is_angle in enumerate(mask):
        if is_angle:
            cols += [np.sin(x[..., i]), np.cos(x[..., i])]
        else:
            cols.append(x[..., i])
    return np.stack(cols, axis=-1)


def observations_from_states(task: TaskSpec, state_names: tuple[str, ...], states: np.ndarray) -> np.ndarray:
    """Full observations (N, obs_size) at OC states (N, n): physical components copied by name
    (missing ones 0), rays recomputed with the envs' ray caster."""
    from pgbaselines.envs.geometry import RayCaster

    x = np.asarray(states, dtype=np.float64).reshape(-1, len(state_names))
    size = task.observation_size or (len(task.state_components) + task.n_rays)
    obs = np.zeros((x.shape[0], size))
    for c in task.state_components:
        if c.name in state_names:
            obs[:, c.index] = x[:, state_names.index(c.name)]
    if task.n_rays:
        if task.ray_heading_index is None:
            raise NotImplementedError(
                f"inputs = 'full_observation' needs the ray convention (TaskSpec.ray_heading_index) "
                f"in {task.env_id}'s TaskSpec"
            )
        caster = RayCaster(task.obstacles, task.map_bounds, task.ray_max_range)
        pos = obs[:, list(task.position_indices)]
        first_ray = task.first_ray_index
        obs[:, first_ray : first_ray + task.n_rays] = caster.cast(pos, task.ray_angles(obs))
    return obs


def make_features(task: TaskSpec, state_names: tuple[str, ...], angle_names: tuple[str, ...],
                  obs_indices: tuple[int, ...], mode: str) -> Features:
    size = task.observation_size or (len(task.state_components) + task.n_rays)
    if mode == "oc_state":
        return Features(mode, obs_indices, tuple(n in angle_names for n in state_names), size)
    angle_idx = {c.index for c in task.state_components if c.name in angle_names}
    return Features(mode, obs_indices, tuple(i in angle_idx for i in range(size)), size)


class ValueFunction:
    """V_oc: observations (..., obs_size) → values (...) [reward units]."""

    def __init__(self, features: Features, hidden: tuple[int, ...], weights: list[np.ndarray],
                 norm: dict[str, np.ndarray], state_names: tuple[str, ...] = (), terminal_head: bool = False,
                 doom: DoomTest | None = None) -> None:
        import torch as th

        self.features, self.hidden, self.state_names = features, tuple(hidden), tuple(state_names)
        self.terminal_head = bool(terminal_head)
        self.doom = doom  # the doom head (module doc); None = off
        self.norm = {k: np.asarray(v, dtype=np.float64) for k, v in norm.items()}
        self.net = _mlp(len(self.norm["x_mean"]), self.hidden)
        with th.no_grad():
            for p, w in zip(self.net.parameters(), weights, strict=True):
                p.copy_(th.as_tensor(np.asarray(w), dtype=th.float32))
        self.net.eval()
        self._task: TaskSpec | None = None

    def attach_task(self, task: TaskSpec) -> None:
        """Remember the TaskSpec that ``of_states`` rebuilds full observations with (the rays at
        an OC state depend on its obstacles and ray convention). A V_oc fitted or loaded for a task
        is attached to it; the TaskSpec is not part of ``state_dict``."""
        self._task = task

    def predict_features(self, feats: np.ndarray) -> np.ndarray:
        import torch as th

        f = np.asarray(feats, dtype=np.float64)
        z = (f - self.norm["x_mean"]) / self.norm["x_std"]
        with th.no_grad():
            y = self.net(th.as_tensor(z.reshape(-1, z.shape[-1]), dtype=th.float32)).numpy()[:, 0]
        v = y * self.norm["y_std"] + self.norm["y_mean"]
        if "y_min" in self.norm:  # no extrapolation beyond the dataset's returns (e.g. above +1000)
            v = np.clip(v, self.norm["y_min"], self.norm["y_max"])
        return v.reshape(f.shape[:-1]).astype(np.float64)

    @property
    def support(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(low, high) per OC component of the inputs' clip box (±inf: not clipped), or None."""
        if "s_lo" not in self.norm:
            return None
        return self.norm["s_lo"], self.norm["s_hi"]

    def _clip_observations(self, observations: np.ndarray) -> np.ndarray:
        o = np.asarray(observations, dtype=np.float64)
        box = self.support
        if box is None:
            return o
        o = o.copy()
        for i, j in enumerate(self.features.obs_indices):
            if np.isfinite(box[0][i]) or np.isfinite(box[1][i]):
                o[..., j] = np.clip(o[..., j], box[0][i], box[1][i])
        return o

    def _gate(self, values: np.ndarray, positions: np.ndarray, task: TaskSpec | None) -> np.ndarray:
        """The terminal head: r(x) where the position lies in a terminal region."""
        if not self.terminal_head:
            return values
        task = task or self._task
        if task is None:
            raise ValueError("V_oc with a terminal head: attach the TaskSpec (attach_task) before evaluating it")
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        out = task.classify(p)
        v = values.reshape(-1).copy()
        hit = out != OUTCOME_NONE
        v[hit] = task.reward_of_outcome(out[hit])
        return v.reshape(values.shape)

    def _doomed(self, values: np.ndarray, comps: dict[str, np.ndarray], task: TaskSpec | None,
                oc_state: bool) -> np.ndarray:
        """The doom head: the crash's discounted reward where ``doom.py`` certifies a crash."""
        if self.doom is None:
            return values
        task = task or self._task
        if task is None:
            raise ValueError("V_oc with a doom head: attach the TaskSpec (attach_task) before evaluating it")
        doomed, v_doom = self.doom.crash_value(task, {k: c.reshape(-1) for k, c in comps.items()}, oc_state)
        return np.where(doomed, v_doom, values.reshape(-1)).reshape(values.shape)

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        o = np.asarray(observations, dtype=np.float64)
        v = self.predict_features(self.features.from_observations(self._clip_observations(o)))
        if not self.terminal_head and self.doom is None:
            return v
        task = self._task
        if task is None:
            raise ValueError("V_oc with a terminal head: attach the TaskSpec (attach_task) before evaluating it")
        if self.terminal_head:
            v = self._gate(v, o[..., list(task.position_indices)], task)
        # on observations the doom test reads every RL state component (the car's speed too)
        return self._doomed(v, {c.name: o[..., c.index] for c in task.state_components}, task, False)

    def clip_states(self, states: np.ndarray) -> np.ndarray:
        """OC states (..., n) clipped to the support box."""
        x = np.asarray(states, dtype=np.float64)
        box = self.support
        return x if box is None else np.clip(x, box[0], box[1])

    def of_states(self, states: np.ndarray, task: TaskSpec | None = None) -> np.ndarray:
        """V_oc at OC states (..., n) (heatmaps, acceptance, tests)."""
        x = np.asarray(states, dtype=np.float64)
        task = task or self._task
        if self.features.mode == "oc_state":
            v = self.predict_features(_angles_to_sincos(self.clip_states(x), self.features.angle_mask))
        else:
            if task is None:
                raise ValueError("full_observation inputs: pass the TaskSpec to evaluate at OC states")
            obs = observations_from_states(task, self.state_names, self.clip_states(x).reshape(-1, x.shape[-1]))
            v = self.predict_features(self.features.from_observations(obs)).reshape(x.shape[:-1])
        if not self.terminal_head and self.doom is None:
            return v
        if task is None:
            raise ValueError("V_oc with a terminal or doom head: pass or attach the TaskSpec to evaluate it")
        if self.terminal_head:
            ix, iy = (self.state_names.index(n) for n in task.position_names)
            v = self._gate(v, np.stack([x[..., ix], x[..., iy]], axis=-1), task)
        return self._doomed(v, {n: x[..., i] for i, n in enumerate(self.state_names)}, task, True)

    def state_dict(self) -> dict[str, Any]:
        return {
            "mode": self.features.mode, "obs_indices": list(self.features.obs_indices),
            "angle_mask": list(self.features.angle_mask), "obs_size": self.features.obs_size,
            "hidden": list(self.hidden), "state_names": list(self.state_names), "terminal_head": self.terminal_head,
            "doom": None if self.doom is None else self.doom.to_dict(),
            "weights": [p.detach().numpy().copy() for p in self.net.parameters()],
            "norm": {k: v.copy() for k, v in self.norm.items()},
        }

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> ValueFunction:
        feats = Features(str(state["mode"]), tuple(int(i) for i in state["obs_indices"]),
                         tuple(bool(b) for b in state["angle_mask"]), int(state["obs_size"]))
        return cls(feats, tuple(int(h) for h in state["hidden"]), [np.asarray(w) for w in state["weights"]],
                   dict(state["norm"]), tuple(state.get("state_names", ())), bool(state.get("terminal_head", False)),
                   None if state.get("doom") is None else DoomTest.from_dict(state["doom"]))


def _mlp(n_in: int, hidden: tuple[int, ...]) -> Any:
    import torch as th

    layers: list[th.nn.Module] = []
    last = n_in
    for h in hidden:
        layers += [th.nn.Linear(last, h), th.nn.Tanh()]
        last = h
    layers.append(th.nn.Linear(last, 1))
    return th.nn.Sequential(*layers)


def support_box(ds: Dataset, task: TaskSpec, state_names: tuple[str, ...],
                features: Features, cfg: FitConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The clip box (low, high) per OC component: the range of the dataset's trajectory states
    the network is fitted on (terminal-region samples excluded: V_oc is r(x) there; crash
    rollouts excluded when ``crash_weight`` is 0) for every component that is neither a position
    nor an angle; ±inf for those."""
    label = np.asarray(ds.labels)[ds.traj]
    free = label != TERMINAL
    if cfg is not None and cfg.crash_weight == 0.0:
        free &= label != FAILED
    x = ds.states[free] if free.any() else ds.states
    lo, hi = x.min(axis=0).astype(np.float64), x.max(axis=0).astype(np.float64)
    angles = set()
    if features.mode == "oc_state":
        angles = {n for n, a in zip(state_names, features.angle_mask, strict=True) if a}
    else:
        by_index = {c.index: c.name for c in task.state_components}
        angles = {by_index[i] for i, a in enumerate(features.angle_mask) if a and i in by_index}
    for i, n in enumerate(state_names):
        if n in task.position_names or n in angles:
            lo[i], hi[i] = -np.inf, np.inf
    return lo, hi


def validation_mask(ds: Dataset, cfg: FitConfig) -> np.ndarray:
    """The held-out states of the fit (whole trajectories, so validation starts are unseen)."""
    rng = np.random.default_rng(cfg.fit_seed)
    ids = np.unique(ds.traj)
    val_ids = rng.choice(ids, size=max(1, round(cfg.val_fraction * len(ids))), replace=False)
    val = np.isin(ds.traj, val_ids)
    if val.all() or not val.any():
        val = rng.random(len(ds.values)) < cfg.val_fraction
    return val


def fit_value_function(ds: Dataset, features: Features, task: TaskSpec, state_names: tuple[str, ...],
                       cfg: FitConfig, doom: DoomTest | None = None) -> tuple[ValueFunction, dict[str, float]]:
    """Train the MLP on D; returns V_oc and fit stats (validation RMSE [reward units], R², ...):
    ``fit_val_*`` over every validation state (terminal ones at the head's exact value, crash
    rollouts also when their weight is 0), ``fit_val_free_*`` over the free states the network
    is fitted on (weight > 0). ``doom``: the doom head's test (None = no doom head)."""
    import torch as th

    t0 = time.perf_counter()
    if features.mode == "oc_state":
        X = _angles_to_sincos(ds.states, features.angle_mask)
    else:
        X = features.from_observations(observations_from_states(task, state_names, ds.states))
    y = ds.values.astype(np.float64)
    val = validation_mask(ds, cfg)
    tr = ~val
    label = np.asarray(ds.labels)[ds.traj]
    terminal = label == TERMINAL
    weight = np.where(terminal, cfg.terminal_weight, np.where(label == FAILED, cfg.crash_weight, 1.0))
    norm = {
        "x_mean": X[tr].mean(axis=0), "x_std": X[tr].std(axis=0) + 1e-6,
        "y_mean": np.array(y[tr].mean()), "y_std": np.array(y[tr].std() + 1e-6),
        "y_min": np.array(y.min()), "y_max": np.array(y.max()),
    }
    if cfg.clip_to_support:
        norm.update(zip(("s_lo", "s_hi"), support_box(ds, task, state_names, features, cfg), strict=True))
    Z = th.as_tensor((X - norm["x_mean"]) / norm["x_std"], dtype=th.float32)
    T = th.as_tensor((y - norm["y_mean"]) / norm["y_std"], dtype=th.float32)[:, None]
    Wt = th.as_tensor(weight, dtype=th.float32)[:, None]
    threads = th.get_num_threads()
    th.set_num_threads(1)  # a 2×64 MLP gains nothing from threads, and contended ones slow it down
    try:
        th.manual_seed(cfg.fit_seed)
        net = _mlp(X.shape[1], tuple(cfg.hidden))
        opt = th.optim.Adam(net.parameters(), lr=cfg.lr)
        sched = th.optim.lr_scheduler.LambdaLR(opt, lambda k: 1.0 - 0.9 * min(k / cfg.steps, 1.0))
        tr_idx = th.as_tensor(np.flatnonzero(tr))
        va_idx = th.as_tensor(np.flatnonzero(val))
        gen = th.Generator().manual_seed(cfg.fit_seed)
        best, best_state, since, steps = math.inf, None, 0, 0
        while steps < cfg.steps:
            perm = tr_idx[th.randperm(len(tr_idx), generator=gen)]
            for k in range(0, len(perm), cfg.batch_size):
                b = perm[k : k + cfg.batch_size]
                loss = th.sum(Wt[b] * (net(Z[b]) - T[b]) ** 2) / th.clamp(th.sum(Wt[b]), min=1e-9)
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
                steps += 1
                if steps % cfg.eval_every == 0 or steps == cfg.steps:
                    with th.no_grad():
                        w_va = Wt[va_idx]
                        err2 = (net(Z[va_idx]) - T[va_idx]) ** 2
                        vloss = float(th.sum(w_va * err2) / th.clamp(th.sum(w_va), min=1e-9))
                    if vloss < best:
                        best, since = vloss, 0
                        best_state = [p.detach().clone() for p in net.parameters()]
                    else:
                        since += 1
                if steps >= cfg.steps or since >= cfg.patience:
                    break
            if since >= cfg.patience:
                break
        assert best_state is not None
        vf = ValueFunction(features, tuple(cfg.hidden), [p.numpy() for p in best_state], norm, state_names,
                           cfg.terminal_head, doom)
        vf.attach_task(task)
        pred = vf.of_states(ds.states, task)
    finally:
        th.set_num_threads(threads)
    stats = {}
    for name, mask in (("val", val), ("train", tr), ("val_free", val & (weight > 0) & ~terminal)):
        if not mask.any():
            continue
        err = pred[mask] - y[mask]
        rmse = float(np.sqrt(np.mean(err**2)))
        var = float(np.var(y[mask]))
        stats[f"fit_{name}_rmse"] = rmse
        stats[f"fit_{name}_r2"] = float(1.0 - np.mean(err**2) / var) if var > 0 else float("nan")
    stats.update(fit_steps=steps, fit_time=time.perf_counter() - t0, fit_n_train=int(tr.sum()),
                 fit_n_val=int(val.sum()))
    vf.attach_task(task)
    return vf, stats
