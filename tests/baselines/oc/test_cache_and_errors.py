"""Cache hits and keys; bad input gives one-line ConfigErrors; dataset independent of workers."""

from __future__ import annotations

import time

import numpy as np
import pytest

from pgbaselines.baselines import make_baseline
from pgbaselines.baselines.base import BaselineContext
from pgbaselines.baselines.oc.cache import cache_key, cache_root
from pgbaselines.baselines.oc.config import OCConfig
from pgbaselines.baselines.oc.dataset import build_dataset
from pgbaselines.baselines.oc.pipeline import build_or_load, build_value_function, value_config
from pgbaselines.baselines.oc.problem import problem_from_task
from pgbaselines.baselines.oc.selection import select_model
from pgbaselines.core.config_tools import ConfigError

MICRO = {"n_starts": 6, "terminal_samples": 50, "steps": 200, "n_workers": 1, "progress": False, "horizon": 25}


def test_second_build_is_a_fast_cache_hit(car, tmp_path):
    cfg = {**MICRO, "cache_dir": str(tmp_path)}
    vf1, st1 = build_value_function(car, cfg)
    assert st1["cache_hit"] is False and (tmp_path / st1["cache_key"] / "stats.json").exists()
    t0 = time.perf_counter()
    vf2, st2 = build_value_function(car, cfg)
    assert time.perf_counter() - t0 < 1.0
    assert st2["cache_hit"] is True and st2["cache_key"] == st1["cache_key"]
    obs = np.random.default_rng(0).uniform(-3, 3, size=(5, car.observation_size))
    np.testing.assert_allclose(vf1(obs), vf2(obs), rtol=1e-6)
    for key in ("dataset_size", "n_starts", "solve_success_rate", "solve_time_median", "solve_time_p90",
                "n_failed", "n_missed", "n_collision", "fit_val_rmse", "wall_time"):
        assert key in st2


def test_key_changes_with_config_and_task(car, quad):
    base = value_config(MICRO)
    k = cache_key(car, base)
    assert cache_key(car, value_config({**MICRO, "horizon": 26})) != k
    assert cache_key(car, value_config({**MICRO, "steps": 201})) != k
    assert cache_key(quad, base) != k
    assert cache_key(car, value_config({**MICRO, "n_workers": 2, "cache_dir": "/x"})) == k  # no effect on data


def test_the_flat_form_is_split_by_key_name_once():
    """The [baseline.oc] keys reach their sections by name: every field of every section, and
    the oc baseline's config gives the same ValueConfig as the command line's flat keys."""
    import dataclasses

    from pgbaselines.baselines.oc.baseline import OCBaselineConfig
    from pgbaselines.baselines.oc.config import DatasetConfig, FitConfig, ValueConfig

    owners = ValueConfig.flat_keys()
    for section, cls in (("oc", OCConfig), ("dataset", DatasetConfig), ("fit", FitConfig)):
        assert {f.name for f in dataclasses.fields(cls)} == {k for k, s in owners.items() if s == section}
    assert {k for k, s in owners.items() if s is None} == {"cache_dir", "use_cache"}
    assert set(owners) <= {f.name for f in dataclasses.fields(OCBaselineConfig)}  # the flat form holds them all
    given = {"horizon": 26, "n_starts": 7, "steps": 201, "cache_dir": "/x", "use_cache": False}
    cfg = value_config(given)
    assert (cfg.oc.horizon, cfg.dataset.n_starts, cfg.fit.steps, cfg.cache_dir, cfg.use_cache) == (
        26, 7, 201, "/x", False)
    assert OCBaselineConfig(**given).value_config() == cfg
    with pytest.raises(ConfigError, match=r"unknown OC key 'fit\.steps'; valid keys: "):
        value_config({"fit.steps": 201})


def test_cache_root_from_env(monkeypatch, tmp_path):
    monkeypatch.setenv("PGBASELINES_CACHE", str(tmp_path))
    assert cache_root() == tmp_path
    assert cache_root("/a/b") .as_posix() == "/a/b"


def test_dataset_is_independent_of_worker_count(car):
    oc = OCConfig(horizon=25)
    spec = problem_from_task(select_model(car), car, oc)
    cfgs = [value_config({**MICRO, "n_starts": 6, "chunk_size": 2, "n_workers": w}).dataset for w in (1, 2)]
    d1, d2 = (build_dataset(car, spec, oc, c) for c in cfgs)
    np.testing.assert_array_equal(d1.labels, d2.labels)
    np.testing.assert_allclose(d1.values, d2.values)
    np.testing.assert_allclose(d1.states, d2.states)


def _ctx(task):
    return BaselineContext(observation_space=None, action_space=None, policy=None, task_spec=task,  # type: ignore
                           gamma=0.99, gae_lambda=0.95, n_envs=1, n_steps=4, seed=0, device="cpu")


def test_bad_input_one_line_errors(car, tmp_path):
    def one_line(exc_info):
        assert "\n" not in str(exc_info.value)
        return str(exc_info.value)

    b = make_baseline("oc", {**MICRO, "cache_dir": str(tmp_path)})
    with pytest.raises(ConfigError, match="TaskSpec") as e:
        b.setup(_ctx(None))
    one_line(e)
    with pytest.raises(ConfigError, match="unknown OC model 'nope'; valid") as e:
        make_baseline("oc", {"model": "nope"}).setup(_ctx(car))
    one_line(e)
    with pytest.raises(ConfigError, match="horizon: must be a positive") as e:
        make_baseline("oc", {"horizon": 0})
    one_line(e)
    with pytest.raises(ConfigError, match="unknown OC key 'horizn'"):
        value_config({"horizn": 3})
    # every start fails: a hard goal that no 2-step trajectory can reach
    with pytest.raises(ConfigError, match="none of the 6 solved starts gave a usable trajectory") as e:
        build_or_load(car, {**MICRO, "horizon": 2, "goal_constraint": "hard", "cache_dir": str(tmp_path)})
    one_line(e)


def test_a_failing_v_oc_is_refused_unless_the_config_allows_it(car, tmp_path):
    from pgbaselines.baselines.oc.baseline import OptimalControlBaseline

    # 6 starts of a 5-step horizon cannot reach the goal from the start region: figure 1 fails
    tiny = {**MICRO, "horizon": 5, "keep_unconverged": True, "acceptance_paths": 2, "cache_dir": str(tmp_path)}
    refuse = make_baseline("oc", tiny).config
    with pytest.raises(ConfigError, match=r"fails its acceptance check .*require_acceptance = false"):
        OptimalControlBaseline.prepare(refuse, car, 1)
    allow = make_baseline("oc", {**tiny, "require_acceptance": False}).config
    facts = OptimalControlBaseline.prepare(allow, car, 1)
    assert facts["cache_hit"] is True  # the same V_oc, now accepted by the config


@pytest.mark.parametrize(("name", "damage"), [
    ("stats.json", lambda p: p.write_text("{")),
    ("value.npz", lambda p: p.write_bytes(p.read_bytes()[:40])),
    ("dataset.npz", lambda p: p.write_bytes(b"")),
    ("value.json", lambda p: p.unlink()),
    ("entry.json", lambda p: p.write_text('{"key": "someone-else", "files": {}}')),
])
def test_a_damaged_or_foreign_entry_is_rebuilt_in_place(car, tmp_path, capsys, name, damage):
    from pgbaselines.baselines.oc.cache import entry_problem, key_text

    cfg = {**MICRO, "acceptance_paths": 2, "cache_dir": str(tmp_path)}
    _, st1 = build_value_function(car, cfg)
    key = st1["cache_key"]
    damage(tmp_path / key / name)
    text = key_text(car, value_config(cfg))
    assert entry_problem(tmp_path, key, text) is not None
    _, st2 = build_value_function(car, cfg)
    assert st2["cache_hit"] is False and st2["cache_key"] == key
    assert "OC cache: entry" in capsys.readouterr().err  # one-line notice
    assert entry_problem(tmp_path, key, text) is None  # the broken entry was replaced
    _, st3 = build_value_function(car, cfg)
    assert st3["cache_hit"] is True


def test_the_key_covers_library_versions(car, monkeypatch):
    import pgbaselines.baselines.oc.cache as cache

    cfg = value_config(MICRO)
    before = cache_key(car, cfg)
    monkeypatch.setattr(cache, "_versions", lambda: "casadi==0 torch==0 numpy==0")
    assert cache_key(car, cfg) != before
