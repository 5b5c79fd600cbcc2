"""``pgbaselines perf engine``: the vectorised engine against stock-SB3 trials, at the paper settings.

For each baseline, one sb3-engine trial (``BaselinePPO``, what one process of an sb3 grid runs)
and one vectorised cell per K are measured, each in its own spawned process on one torch thread
(so each row's peak memory is its own), one after the other:

- seconds per PPO iteration, CPU time of the process (less sensitive to other load on the
  machine than wall time), after one warm-up iteration; every recorded metric, the baseline's
  hooks and the periodic evaluation (one evaluation measured and charged at the paper's rate of
  one per ``EVAL_EVERY`` iterations) included;
- the reference: K stock-SB3 trials' work on the same core = K × the sb3 trial's seconds;
- throughput ratio = K × t_sb3 / t_vectorized(K), the engine's target
  (``TARGETS``: vpi and oc ≥ 12× at K = 10, ≥ 20× at K = 30 and ≥ 30× at K = 64; stein and
  qprop ≥ 10× at K = 10);
- peak resident memory of the process (``ru_maxrss``; target ≤ 3 GB at K = 64, ``MEMORY_TARGETS_MB``);
- where the vectorised time goes: rollout (of which env step), GAE, baseline hooks, PPO
  update, metrics and evaluation, as shares of the iteration.

With ``repeats`` R > 1 every measurement is taken R times (round r: the sb3 trial, then each K,
each in a fresh process, so a change of load hits a round's rows alike); a row shows the median
and the range (min–max) of the R values of each figure, the ratio of round r being
K × t_sb3,r / t_vectorized,r, and its verdict is the median's.

``cell_cost_rows`` (``pgbaselines perf engine-cost``) compares the baselines with each other
instead: one vectorised cell of K seeds per (env, baseline), all built in this process, one
warm-up iteration each, then rounds in which every cell runs one iteration in turn (interleaved,
so a change of load on a shared machine hits every cell alike). Per cell: the median CPU and
wall seconds per iteration, their ratios to the same env's ``vpi`` cell, and the shares of the
wall time spent in the baseline's hooks and in the PPO update (evaluation not included).
"""

from __future__ import annotations

import resource
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any

ENV_ID = "pgbaselines/CarNav-v2"  # the `paper` grid's car task, whose settings the rows use
EVAL_EVERY = 10  # the paper experiment evaluates every 10 iterations
TARGETS: dict[tuple[str, int], float] = {("vpi", 10): 12.0, ("vpi", 30): 20.0, ("vpi", 64): 30.0,
                                         ("oc", 10): 12.0, ("oc", 30): 20.0, ("oc", 64): 30.0,
                                         ("stein", 10): 10.0, ("qprop", 10): 10.0}
MEMORY_TARGETS_MB: dict[int, float] = {64: 3072.0}  # [MB] peak resident memory of a K-seed cell


def _trials(baseline: str, k: int, engine: str, env: str = ENV_ID) -> list[Any]:
    from pgbaselines.run.config import load_experiment

    exp = load_experiment("paper", [f"engine={engine}", f"seeds={list(range(k))}"], envs=[env],
                          baselines=[baseline])
    return exp.trials()


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


def measure_sb3(baseline: str, iterations: int) -> dict[str, Any]:
    """One sb3-engine trial: CPU seconds per iteration (evaluation charged at its rate)."""
    import torch as th

    from pgbaselines.run.trial import build_model, evaluate_policy_outcomes

    th.set_num_threads(1)
    (trial,) = _trials(baseline, 1, "sb3")
    model = build_model(trial)
    steps = trial.ppo.n_steps * trial.ppo.n_envs
    model.learn(steps)  # warm-up
    t0 = time.process_time()
    model.learn(steps * iterations, reset_num_timesteps=False)
    per_iteration = (time.process_time() - t0) / iterations
    t0 = time.process_time()
    evaluate_policy_outcomes(model, trial.env_id, trial.eval.episodes, trial.seed + trial.eval.seed_offset,
                             trial.env_config, trial.eval.deterministic)
    evaluation = time.process_time() - t0
    return {"seconds": per_iteration + evaluation / EVAL_EVERY, "peak_mb": _peak_mb()}


def measure_vectorized(baseline: str, k: int, iterations: int) -> dict[str, Any]:
    """One vectorised cell of K seeds: CPU seconds per iteration and where they go."""
    import torch as th

    from pgbaselines.engine.cell import CellTrainer
    from pgbaselines.run.trial import build_model

    th.set_num_threads(1)
    trials = _trials(baseline, k, "vectorized")
    first = trials[0]
    trainer = CellTrainer([build_model(t) for t in trials], [t.seed for t in trials], first.env_id,
                          first.env_config, first.ppo, first.env_seeding, first.device)
    trainer.plan(first.iterations)
    trainer.iterate()  # warm-up
    trainer.timings = dict.fromkeys(trainer.timings, 0.0)
    t0, w0 = time.process_time(), time.perf_counter()
    for _ in range(iterations):
        trainer.iterate()
    per_iteration = (time.process_time() - t0) / iterations
    wall = (time.perf_counter() - w0) / iterations
    t0 = time.process_time()
    trainer.evaluate(first.eval.episodes, first.eval.seed_offset, first.eval.deterministic)
    evaluation = (time.process_time() - t0) / EVAL_EVERY
    seconds = per_iteration + evaluation
    # shares of the wall time of an iteration (the timings are wall clock inside the process)
    shares = {name: value / iterations / wall * per_iteration / seconds for name, value in trainer.timings.items()}
    shares["evaluation"] = evaluation / seconds
    trainer.close()
    return {"seconds": seconds, "peak_mb": _peak_mb(), "shares": shares}


def cell_cost_rows(baselines: Sequence[str], envs: Sequence[str], k: int, iterations: int) -> list[dict[str, Any]]:
    """One row per (env, baseline): a K-seed vectorised cell's seconds per iteration against vpi's."""
    import numpy as np
    import torch as th
    from rich.console import Console

    from pgbaselines.engine.cell import CellTrainer
    from pgbaselines.run.runner import prepare_shared
    from pgbaselines.run.trial import build_model

    names = ["vpi", *[b for b in baselines if b != "vpi"]]
    threads = th.get_num_threads()
    th.set_num_threads(1)
    trainers: dict[tuple[str, str], Any] = {}
    try:
        for env in envs:
            for name in names:
                trials = _trials(name, k, "vectorized", env)
                prepare_shared(trials[:1], 1, Console(stderr=True, quiet=True))  # V_oc into its cache
                first = trials[0]
                trainer = CellTrainer([build_model(t) for t in trials], [t.seed for t in trials], first.env_id,
                                      first.env_config, first.ppo, first.env_seeding, first.device)
                trainer.plan(first.iterations)
                trainer.iterate()  # warm-up: Q-Prop's replay filled, φ and Q_w warm
                trainer.timings = dict.fromkeys(trainer.timings, 0.0)
                trainers[(env, name)] = trainer
        cpu: dict[tuple[str, str], list[float]] = {key: [] for key in trainers}
        wall: dict[tuple[str, str], list[float]] = {key: [] for key in trainers}
        for _ in range(iterations):
            for key, trainer in trainers.items():
                c0, w0 = time.process_time(), time.perf_counter()
                trainer.iterate()
                cpu[key].append(time.process_time() - c0)
                wall[key].append(time.perf_counter() - w0)
    finally:
        for trainer in trainers.values():
            trainer.close()
        th.set_num_threads(threads)
    rows = []
    for (env, name), trainer in trainers.items():
        c, w = float(np.median(cpu[(env, name)])), float(np.median(wall[(env, name)]))
        ref_c, ref_w = float(np.median(cpu[(env, "vpi")])), float(np.median(wall[(env, "vpi")]))
        total = sum(wall[(env, name)])
        rows.append({
            "env": env.removeprefix("pgbaselines/"), "baseline": name, "K": k,
            "CPU s/iter": round(c, 3), "× vpi (CPU)": round(c / ref_c, 2),
            "wall s/iter": round(w, 3), "× vpi (wall)": round(w / ref_w, 2),
            "baseline hooks %": round(100 * trainer.timings["baseline"] / total),
            "update %": round(100 * trainer.timings["update"] / total),
            "rollout %": round(100 * trainer.timings["rollout"] / total),
        })
    return rows


def _in_subprocess(function: Any, *args: Any) -> dict[str, Any]:
    with ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn")) as pool:
        return pool.submit(function, *args).result()


def engine_perf_rows(baselines: Sequence[str] = ("vpi", "oc", "stein", "qprop"), ks: Sequence[int] = (1, 10, 30, 64),
                     iterations: int = 3, repeats: int = 1) -> list[dict[str, Any]]:
    """One row per (baseline, K): the vectorised cell beside K sb3 trials' work, the median and
    range of ``repeats`` rounds."""
    from rich.console import Console

    from pgbaselines.run.runner import prepare_shared

    for baseline in baselines:  # V_oc into the cache once, outside the measured processes
        prepare_shared(_trials(baseline, 1, "sb3"), 1, Console(stderr=True, quiet=True))
    rows = []
    for baseline in baselines:
        sb3: list[dict[str, Any]] = []
        vec: dict[int, list[dict[str, Any]]] = {k: [] for k in ks}
        for _ in range(repeats):
            sb3.append(_in_subprocess(measure_sb3, baseline, iterations))
            for k in ks:
                vec[k].append(_in_subprocess(measure_vectorized, baseline, k, iterations))
        rows += [_row(baseline, k, sb3, vec[k]) for k in ks]
    return rows


def _spread(values: Sequence[float], digits: int) -> tuple[float, str]:
    """(median, "median (min–max)") of one figure's repeats; the median alone for one value."""
    import numpy as np

    median = float(np.median(values))
    if len(values) == 1:
        return median, f"{median:.{digits}f}"
    return median, f"{median:.{digits}f} ({min(values):.{digits}f}–{max(values):.{digits}f})"


def _row(baseline: str, k: int, sb3: list[dict[str, Any]], vec: list[dict[str, Any]]) -> dict[str, Any]:
    import numpy as np

    ratios = [k * s["seconds"] / v["seconds"] for s, v in zip(sb3, vec, strict=True)]
    ratio, ratio_text = _spread(ratios, 1)
    target = TARGETS.get((baseline, k))
    peak = max(v["peak_mb"] for v in vec)
    memory = MEMORY_TARGETS_MB.get(k)
    shares = {name: float(np.median([v["shares"][name] for v in vec])) for name in vec[0]["shares"]}
    return {
        "baseline": baseline, "K": k,
        "sb3 s/iter (1 seed)": _spread([s["seconds"] for s in sb3], 3)[1],
        "vectorized s/iter": _spread([v["seconds"] for v in vec], 3)[1],
        "throughput ratio": ratio_text,
        "target": "-" if target is None else f"≥ {target:g}×",
        "met": "-" if target is None else ("yes" if ratio >= target else "no"),
        "peak MB (vectorized / sb3)": f"{peak:.0f} / {max(s['peak_mb'] for s in sb3):.0f}"
                                      + ("" if memory is None else f" ({'≤' if peak <= memory else '>'} {memory:.0f})"),
        "rollout % (env step %)": f"{100 * shares['rollout']:.0f} ({100 * shares['env_step']:.0f})",
        "gae / baseline / update / metrics / eval %": " / ".join(
            f"{100 * shares[n]:.0f}" for n in ("gae", "baseline", "update", "metrics", "evaluation")),
    }


def stacking_rows(ks: Sequence[int] = (10, 30), batch: int = 64, repeat: int = 50) -> list[dict[str, Any]]:
    """The two ways of stacking K actor-critics, forward and backward of one minibatch of the
    update: the engine's batched matmuls (``StackedActorCritic``) against ``torch.vmap`` over
    ``torch.func.functional_call`` of SB3's modules with stacked parameters."""
    return [_stacking_row(k, batch, repeat) for k in ks]


def _stacking_row(k: int, batch: int, repeat: int) -> dict[str, Any]:
    import copy
    import timeit

    import torch as th
    from torch.func import functional_call, stack_module_state, vmap

    from pgbaselines.engine.stacked import StackedActorCritic
    from pgbaselines.run.trial import build_model

    th.set_num_threads(1)
    policies = [build_model(t).policy for t in _trials("vpi", k, "vectorized")]
    net = StackedActorCritic(policies, "tanh")
    obs = th.randn(k, batch, net.obs_mean.shape[1], generator=th.Generator().manual_seed(0))
    params, _ = stack_module_state(policies)
    for tensor in params.values():
        tensor.requires_grad_(True)
    base = copy.deepcopy(policies[0]).to("meta")

    def part(p: dict[str, th.Tensor], prefix: str) -> dict[str, th.Tensor]:
        return {n.removeprefix(prefix): t for n, t in p.items() if n.startswith(prefix)}

    def heads(p: dict[str, th.Tensor], x: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        latent_pi, latent_vf = functional_call(base.mlp_extractor, part(p, "mlp_extractor."), (x,))
        return (functional_call(base.action_net, part(p, "action_net."), (latent_pi,)),
                functional_call(base.value_net, part(p, "value_net."), (latent_vf,)))

    batched_heads = vmap(heads)

    def stacked() -> None:
        mean, values, log_std = net.forward_features(obs)
        (mean.sum() + values.sum() + log_std.sum()).backward()
        net.flat.grad = None

    def vmapped() -> None:
        mean, values = batched_heads(params, obs)
        (mean.sum() + values.sum() + params["log_std"].sum()).backward()
        for tensor in params.values():
            tensor.grad = None

    seconds = {}
    for name, fn in (("stacked", stacked), ("vmap", vmapped)):
        fn()  # warm-up
        seconds[name] = min(timeit.repeat(fn, number=repeat, repeat=3)) / repeat
    return {"K": k, "batched matmuls ms": round(1e3 * seconds["stacked"], 2),
            "vmap(functional_call) ms": round(1e3 * seconds["vmap"], 2),
            "vmap / batched": round(seconds["vmap"] / seconds["stacked"], 2)}
