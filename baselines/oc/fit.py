"""Fit the continuous V_oc(x) on the dataset D (paper §III-C: "employ any regression model").

A small tanh MLP on normalised inputs and targets (Adam, early stopping on a validation split
made *by trajectory*, so validation states come from unseen starts). Inputs (``FitConfig.inputs``):

- ``"oc_state"`` (paper text, default): the OC state x extracted from the observation by the
  TaskSpec indices; periodic components (θ) enter as (sin, cos).
- ``"full_observation"`` (the authors' public code): the whole RL observation, with the lidar /
  rangefinder rays recomputed at x by ``pgbaselines.envs.geometry`` (the envs' own ray caster,
  ray k at ``TaskSpec.ray_angles``: sign·heading + 2πk/n); RL components that the
  OC state lacks (the car's v, ω) are 0.

``ValueFunction`` is plain numpy in and out and carries its weights and normalisers, so a saved
baseline reloads without re-solving.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from pgbaselines.baselines.oc.config import FitConfig
from pgbaselines.baselines.oc.dataset import Dataset
from pgbaselines.envs.task_spec import TaskSpec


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
                 norm: dict[str, np.ndarray], state_names: tuple[str, ...] = ()) -> None:
        import torch as th

        self.features, self.hidden, self.state_names = features, tuple(hidden), tuple(state_names)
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

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        return self.predict_features(self.features.from_observations(observations))

    def of_states(self, states: np.ndarray, task: TaskSpec | None = None) -> np.ndarray:
        """V_oc at OC states (..., n) (heatmaps, tests)."""
        x = np.asarray(states, dtype=np.float64)
        if self.features.mode == "oc_state":
            return self.predict_features(_angles_to_sincos(x, self.features.angle_mask))
        task = task or self._task
        if task is None:
            raise ValueError("full_observation inputs: pass the TaskSpec to evaluate at OC states")
        obs = observations_from_states(task, self.state_names, x.reshape(-1, x.shape[-1]))
        return self(obs).reshape(x.shape[:-1])

    def state_dict(self) -> dict[str, Any]:
        return {
            "mode": self.features.mode, "obs_indices": list(self.features.obs_indices),
            "angle_mask": list(self.features.angle_mask), "obs_size": self.features.obs_size,
            "hidden": list(self.hidden), "state_names": list(self.state_names),
            "weights": [p.detach().numpy().copy() for p in self.net.parameters()],
            "norm": {k: v.copy() for k, v in self.norm.items()},
        }

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> ValueFunction:
        feats = Features(str(state["mode"]), tuple(int(i) for i in state["obs_indices"]),
                         tuple(bool(b) for b in state["angle_mask"]), int(state["obs_size"]))
        return cls(feats, tuple(int(h) for h in state["hidden"]), [np.asarray(w) for w in state["weights"]],
                   dict(state["norm"]), tuple(state.get("state_names", ())))


def _mlp(n_in: int, hidden: tuple[int, ...]) -> Any:
    import torch as th

    layers: list[th.nn.Module] = []
    last = n_in
    for h in hidden:
        layers += [th.nn.Linear(last, h), th.nn.Tanh()]
        last = h
    layers.append(th.nn.Linear(last, 1))
    return th.nn.Sequential(*layers)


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
                       cfg: FitConfig) -> tuple[ValueFunction, dict[str, float]]:
    """Train the MLP on D; returns V_oc and fit stats (validation RMSE [reward units], R², ...)."""
    import torch as th

    t0 = time.perf_counter()
    if features.mode == "oc_state":
        X = _angles_to_sincos(ds.states, features.angle_mask)
    else:
        X = features.from_observations(observations_from_states(task, state_names, ds.states))
    y = ds.values.astype(np.float64)
    val = validation_mask(ds, cfg)
    tr = ~val
    norm = {
        "x_mean": X[tr].mean(axis=0), "x_std": X[tr].std(axis=0) + 1e-6,
        "y_mean": np.array(y[tr].mean()), "y_std": np.array(y[tr].std() + 1e-6),
        "y_min": np.array(y.min()), "y_max": np.array(y.max()),
    }
    Z = th.as_tensor((X - norm["x_mean"]) / norm["x_std"], dtype=th.float32)
    T = th.as_tensor((y - norm["y_mean"]) / norm["y_std"], dtype=th.float32)[:, None]
    threads = th.get_num_threads()
    th.set_num_threads(1)  # a 2×64 MLP: 1 thread is ~50× faster than 2 contended ones here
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
                loss = th.mean((net(Z[b]) - T[b]) ** 2)
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
                steps += 1
                if steps % cfg.eval_every == 0 or steps == cfg.steps:
                    with th.no_grad():
                        vloss = float(th.mean((net(Z[va_idx]) - T[va_idx]) ** 2))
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
        vf = ValueFunction(features, tuple(cfg.hidden), [p.numpy() for p in best_state], norm, state_names)
        pred = vf.predict_features(X)
    finally:
        th.set_num_threads(threads)
    stats = {}
    for name, mask in (("val", val), ("train", tr)):
        err = pred[mask] - y[mask]
        rmse = float(np.sqrt(np.mean(err**2)))
        var = float(np.var(y[mask]))
        stats[f"fit_{name}_rmse"] = rmse
        stats[f"fit_{name}_r2"] = float(1.0 - np.mean(err**2) / var) if var > 0 else float("nan")
    stats.update(fit_steps=steps, fit_time=time.perf_counter() - t0, fit_n_train=int(tr.sum()),
                 fit_n_val=int(val.sum()))
    vf.attach_task(task)
    return vf, stats
