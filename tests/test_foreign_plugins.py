"""Code nobody here wrote, on every path the suite takes it in: baseline entry points that fail to
load or are not baselines, a baseline that raises when built or hands back advantages of the wrong
shape, NaN or text diagnostics, gymnasium envs of another package with spaces the policy cannot
take or that cannot be built, an env adapter that raises, and plug-in commands that raise or that
typer cannot build. Each is refused in one line naming the plug-in, before anything is written,
and the suite's own baselines and commands keep working."""

from __future__ import annotations

import importlib.metadata
import math
import sys
import textwrap
import warnings
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import tomli_w
from typer.testing import CliRunner

import pgbaselines.envs.adapters as adapters_module
from pgbaselines.baselines import Baseline
from pgbaselines.baselines import registry as registry_module
from pgbaselines.baselines.base import checked_advantages, checked_diagnostics
from pgbaselines.cli import app
from pgbaselines.cli_errors import OneLineErrorGroup
from pgbaselines.envs.adapters import EnvAdapter, register_adapter

PLUGIN_MODULE = "foreign_plugins_pkg"
PLUGIN_SOURCE = '''
from dataclasses import dataclass

import numpy as np

from pgbaselines.baselines import Baseline


class RaisesInInit(Baseline):
    summary = "raises when built"

    def __init__(self, config=None):
        raise RuntimeError("boom in init")


class WrongShape(Baseline):
    summary = "advantages of the wrong shape"

    def advantages(self, rollout):
        return np.zeros(3)


class NanAdvantages(Baseline):
    summary = "NaN advantages"

    def advantages(self, rollout):
        return rollout.critic_advantages * np.nan


class TextDiagnostics(Baseline):
    summary = "a diagnostic that is text"

    def fit_before_update(self, rollout):
        return {"spread": "wide"}


class ClaimsVpi(Baseline):
    name = "vpi"
    summary = "takes a name the suite already has"


class DictConfig(Baseline):
    summary = "its Config is not a dataclass"
    Config = dict


class SummaryNumber(Baseline):
    summary = 42


class NotABaseline:
    summary = "not a Baseline subclass"


def a_function():
    return None
'''

TINY = {"name": "foreign", "envs": ["pgbaselines/CarNav-v1"], "baselines": ["vpi"], "seeds": [0], "iterations": 1,
        "ppo": {"n_steps": 32, "batch_size": 32, "n_epochs": 1}, "eval": {"every_iterations": 1, "episodes": 1},
        "save_model": False}


@pytest.fixture(scope="module")
def plugin_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("plugins")
    (folder / f"{PLUGIN_MODULE}.py").write_text(textwrap.dedent(PLUGIN_SOURCE))
    sys.path.insert(0, str(folder))
    yield folder
    sys.path.remove(str(folder))
    sys.modules.pop(PLUGIN_MODULE, None)


@pytest.fixture
def with_entry_points(plugin_path: Path, monkeypatch: pytest.MonkeyPatch):
    """Installs baseline entry points (name → "module:attr") into an isolated registry."""
    registry_module.available_baselines()  # the built-ins registered first, into the real registry

    def install(points: dict[str, str]) -> None:
        eps = [importlib.metadata.EntryPoint(name=n, value=v, group=registry_module.ENTRY_POINT_GROUP)
               for n, v in points.items()]
        monkeypatch.setattr(registry_module, "entry_points",
                            lambda group: eps if group == registry_module.ENTRY_POINT_GROUP else [])
        monkeypatch.setattr(registry_module, "_REGISTRY",
                            {k: v for k, v in registry_module._REGISTRY.items() if v.__module__ != PLUGIN_MODULE})
        monkeypatch.setattr(registry_module, "_REJECTED", {})
        monkeypatch.setattr(registry_module, "_discovered", False)

    return install


def _experiment(tmp: Path, **change: object) -> str:
    path = tmp / "exp.toml"
    path.write_text(tomli_w.dumps({**TINY, **change}))
    return str(path)


def _one_line_error(args: list[str], code: int = 2) -> str:
    result = CliRunner().invoke(app, args)
    lines = [line for line in result.output.splitlines() if line.strip() and not line.startswith("warning: ")]
    assert result.exit_code == code and len(lines) == 1 and lines[0].startswith("error: "), (args, result.output)
    assert "Traceback" not in result.output, result.output
    return lines[0]


# ---- baseline entry points that cannot be registered --------------------------------------------------------
BROKEN_ENTRY_POINTS = {
    "module missing": ("no_such_module_xyz:Thing", "ModuleNotFoundError"),
    "attribute missing": (f"{PLUGIN_MODULE}:NoSuchClass", "AttributeError"),
    "name already taken": (f"{PLUGIN_MODULE}:ClaimsVpi", "'vpi' is already registered"),
    "Config not a dataclass": (f"{PLUGIN_MODULE}:DictConfig", "Config must be a dataclass"),
    "summary not text": (f"{PLUGIN_MODULE}:SummaryNumber", "summary must be a string"),
    "class not a Baseline": (f"{PLUGIN_MODULE}:NotABaseline", "must decorate a Baseline subclass"),
    "a function": (f"{PLUGIN_MODULE}:a_function", "names a function"),
}


@pytest.mark.parametrize("case", sorted(BROKEN_ENTRY_POINTS))
def test_a_broken_baseline_entry_point_is_left_out_with_its_reason(case, with_entry_points, tmp_path):
    target, reason = BROKEN_ENTRY_POINTS[case]
    with_entry_points({"foreign": target})
    with pytest.warns(UserWarning, match="entry point foreign = .* not loaded"):
        known = registry_module.available_baselines()
    assert "foreign" not in known and {"vpi", "stein", "qprop", "oc"} <= set(known)
    assert reason in registry_module.rejected_plugins()["foreign"]
    assert known["vpi"].__module__ == "pgbaselines.baselines.vpi"  # the suite's own is never replaced
    listing = CliRunner().invoke(app, ["list", "--json"])
    assert listing.exit_code == 0 and '"vpi"' in listing.output, listing.output
    line = _one_line_error(["run", _experiment(tmp_path, baselines=["foreign"]), "--out", str(tmp_path / "run")])
    assert "unknown baseline 'foreign'" in line and reason in line, line
    assert not (tmp_path / "run").exists()


def test_an_unknown_baseline_names_close_matches(tmp_path):
    line = _one_line_error(["run", _experiment(tmp_path, baselines=["stien"]), "--out", str(tmp_path / "run")])
    assert "did you mean stein?" in line, line


def test_a_baseline_that_raises_when_built_is_refused_before_any_trial(with_entry_points, tmp_path):
    with_entry_points({"raises": f"{PLUGIN_MODULE}:RaisesInInit"})
    line = _one_line_error(["run", _experiment(tmp_path, baselines=["raises"]), "--out", str(tmp_path / "run")])
    assert "baseline 'raises'" in line and "cannot be built from its config: RuntimeError: boom in init" in line
    assert not (tmp_path / "run").exists()


# ---- what a baseline's hooks hand back -----------------------------------------------------------------------
ADVANTAGES = {
    "wrong shape": (np.zeros(3), "of shape (3,), expected (4, 2)"),
    "transposed": (np.zeros((2, 4)), "of shape (2, 4), expected (4, 2)"),
    "one NaN": (np.where(np.eye(4, 2) > 0, np.nan, 0.0), "returned 2 non-finite advantage(s) (NaN or ±inf) of 8"),
    "inf": (np.full((4, 2), np.inf), "returned 8 non-finite"),
    "text": ([["a", "b"]] * 4, "not an array of numbers"),
    "None": (None, "of shape (), expected (4, 2)"),
    "ragged": ([[1.0], [1.0, 2.0]], "not an array of numbers"),
}


@pytest.mark.parametrize("case", sorted(ADVANTAGES))
def test_advantages_of_the_wrong_shape_or_not_finite_name_the_baseline(case):
    raw, message = ADVANTAGES[case]
    with pytest.raises(ValueError, match="baseline 'foreign'") as info:
        checked_advantages("foreign", raw, (4, 2))
    assert message in str(info.value) and "\n" not in str(info.value), str(info.value)


def test_good_advantages_pass_unchanged():
    a = np.arange(8, dtype=np.float32).reshape(4, 2)
    assert checked_advantages("vpi", a, (4, 2)) is a  # no copy: the harness writes the buffer only when changed
    assert checked_advantages("vpi", a.astype(np.float64), (4, 2)).dtype == np.float32


DIAGNOSTICS = {
    "text value": ({"spread": "wide"}, "diagnostic 'spread' is 'wide', not a number"),
    "list value": ({"spread": [1.0]}, "diagnostic 'spread' is [1.0], not a number"),
    "complex value": ({"spread": 1j}, "not a number"),
    "key not text": ({3: 1.0}, "diagnostic 3 is 1.0, not a number"),
    "not a dict": ([1.0], "must return a dict of diagnostics, got list"),
}


@pytest.mark.parametrize("case", sorted(DIAGNOSTICS))
def test_diagnostics_that_are_not_numbers_name_the_baseline_and_the_hook(case):
    values, message = DIAGNOSTICS[case]
    with pytest.raises(ValueError, match="baseline 'foreign': fit_before_update") as info:
        checked_diagnostics("foreign", "fit_before_update", values)
    assert message in str(info.value), str(info.value)


def test_numeric_diagnostics_pass_with_nan_kept():
    out = checked_diagnostics("vpi", "fit_after_update", {"a": np.float32(0.5), "b": 2, "c": float("nan")})
    assert list(out) == ["baseline/a", "baseline/b", "baseline/c"] and out["baseline/a"] == 0.5
    assert math.isnan(out["baseline/c"]) and checked_diagnostics("vpi", "fit_after_update", None) == {}


@pytest.mark.parametrize(("entry", "message"), [
    ("WrongShape", "returned advantages of shape (3,), expected (32, 1)"),
    ("NanAdvantages", "returned 32 non-finite advantage(s)"),
    ("TextDiagnostics", "fit_before_update diagnostic 'spread' is 'wide', not a number"),
])
def test_the_harness_stops_at_the_first_bad_hook_output(entry, message, with_entry_points):
    from stable_baselines3.common.env_util import make_vec_env

    from pgbaselines.harness.ppo import BaselinePPO

    with_entry_points({"foreign": f"{PLUGIN_MODULE}:{entry}"})
    env = make_vec_env("Pendulum-v1", n_envs=1, seed=0)
    model = BaselinePPO("MlpPolicy", env, baseline="foreign", n_steps=32, batch_size=32, n_epochs=1, device="cpu",
                        seed=0)
    with pytest.raises(ValueError, match="baseline 'foreign'") as info:
        model.learn(32)
    assert message in str(info.value), str(info.value)


# ---- envs of another package -----------------------------------------------------------------------------------
class ForeignEnv(gym.Env):
    """A gymnasium env of "another package", with the spaces it is given."""

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, fail: bool = False) -> None:
        if fail:
            raise RuntimeError("simulator licence not found")
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


BOX = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
FOREIGN_ENVS = {
    "Dict observations": ("foreign/DictObs-v0", {"observation_space": gym.spaces.Dict({"a": BOX}),
                                                "action_space": BOX}, "observation space Dict("),
    "Tuple actions": ("foreign/TupleAct-v0", {"observation_space": BOX,
                                             "action_space": gym.spaces.Tuple((BOX, BOX))}, "action space Tuple("),
    "Text observations": ("foreign/TextObs-v0", {"observation_space": gym.spaces.Text(5), "action_space": BOX},
                          "observation space Text("),
    "constructor raises": ("foreign/Broken-v0", {"observation_space": BOX, "action_space": BOX, "fail": True},
                           "env 'foreign/Broken-v0' cannot be built: RuntimeError: simulator licence not found"),
}


@pytest.fixture(scope="module")
def foreign_envs():
    for env_id, kwargs, _ in FOREIGN_ENVS.values():
        gym.register(env_id, entry_point=ForeignEnv, kwargs=kwargs, max_episode_steps=5)
    yield
    for env_id, _, _ in FOREIGN_ENVS.values():
        gym.registry.pop(env_id, None)


@pytest.mark.parametrize("case", sorted(FOREIGN_ENVS))
@pytest.mark.parametrize("baseline", ["vpi", "stein"])
def test_a_foreign_env_the_policy_cannot_take_is_refused_in_one_line(case, baseline, foreign_envs, tmp_path):
    env_id, _, message = FOREIGN_ENVS[case]
    line = _one_line_error(["run", _experiment(tmp_path, envs=[env_id], baselines=[baseline]),
                            "--out", str(tmp_path / "run")])
    assert message in line, line
    if "space" in message:
        assert "flatten it" in line, line
    assert not (tmp_path / "run").exists()


@dataclass(frozen=True)
class NoKnobs:
    max_episode_steps: int = 5


def _adapter_build(cfg: NoKnobs) -> gym.Env:
    raise OSError("the simulator's shared library is missing")


def test_an_env_adapter_whose_build_raises_is_refused_in_one_line(monkeypatch, tmp_path):
    monkeypatch.setattr(adapters_module, "_ADAPTERS", dict(adapters_module.adapters()))
    register_adapter(EnvAdapter("foreign/Adapted-v0", "an adapter that cannot build", NoKnobs, _adapter_build,
                                lambda cfg: None))
    line = _one_line_error(["run", _experiment(tmp_path, envs=["foreign/Adapted-v0"]), "--out", str(tmp_path / "r")])
    assert "env 'foreign/Adapted-v0' cannot be built: OSError: the simulator's shared library is missing" in line
    assert not (tmp_path / "r").exists()


# ---- plug-in commands --------------------------------------------------------------------------------------------
COMMANDS_SOURCE = '''
from pgbaselines.core.config_tools import ConfigError


def crashes(count: int = 1) -> None:
    raise RuntimeError(f"plug-in bug\\nover {count} lines")


def refuses(name: str = "x") -> None:
    raise ConfigError(f"name: {name!r} is not allowed; any other name is")


def missing_file() -> None:
    open("/no/such/file/anywhere")


def unbuildable(values: "NoSuchType") -> None:  # typer resolves it when it builds the command line
    print(values)


def fine() -> None:
    print("fine")


NOT_CALLABLE = 3
'''
COMMAND_CASES = {
    "raises RuntimeError": (["crashes", "--count", "2"], 1, "command 'crashes' (ext_cmds_pkg:crashes) failed: "
                                                           "RuntimeError: plug-in bug over 2 lines"),
    "raises ConfigError": (["refuses"], 2, "error: name: 'x' is not allowed"),
    "opens a missing file": (["missing-file"], 2, "no such file or folder: /no/such/file/anywhere"),
    "bad option value": (["crashes", "--count", "two"], 2, "Invalid value for '--count'"),
}


@pytest.fixture
def plugin_app(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    import typer

    from pgbaselines import cli

    (tmp_path / "ext_cmds_pkg.py").write_text(COMMANDS_SOURCE)
    monkeypatch.syspath_prepend(str(tmp_path))
    names = {"crashes": "crashes", "refuses": "refuses", "missing-file": "missing_file", "unbuildable": "unbuildable",
             "fine": "fine", "not-callable": "NOT_CALLABLE"}
    eps = [importlib.metadata.EntryPoint(name=n, value=f"ext_cmds_pkg:{a}", group=cli.COMMAND_GROUP)
           for n, a in names.items()]
    monkeypatch.setattr(cli, "entry_points", lambda group: eps if group == cli.COMMAND_GROUP else [])
    fresh = typer.Typer(cls=OneLineErrorGroup)  # the suite's root group: usage errors in one line
    fresh.command("list")(lambda: None)
    monkeypatch.setattr(cli, "app", fresh)
    cli.add_plugin_commands()
    yield fresh
    sys.modules.pop("ext_cmds_pkg", None)


@pytest.mark.parametrize("case", sorted(COMMAND_CASES))
def test_a_plugin_command_that_fails_is_one_line(case, plugin_app):
    args, code, message = COMMAND_CASES[case]
    result = CliRunner().invoke(plugin_app, args)
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == code and message in lines[-1] and "Traceback" not in result.output, result.output
    if code == 1:
        assert len(lines) == 1, result.output


def test_plugin_commands_that_cannot_be_built_are_skipped_and_the_rest_work(plugin_app):
    commands = {c.name for c in plugin_app.registered_commands}
    assert {"crashes", "refuses", "fine"} <= commands and not {"unbuildable", "not-callable"} & commands
    result = CliRunner().invoke(plugin_app, ["fine"])
    assert result.exit_code == 0 and result.output == "fine\n", result.output


def test_skipped_commands_name_why(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys):
    import typer

    from pgbaselines import cli

    (tmp_path / "ext_cmds_pkg2.py").write_text(COMMANDS_SOURCE)
    monkeypatch.syspath_prepend(str(tmp_path))
    eps = [importlib.metadata.EntryPoint(name=n, value=f"ext_cmds_pkg2:{a}", group=cli.COMMAND_GROUP)
           for n, a in (("unbuildable", "unbuildable"), ("not-callable", "NOT_CALLABLE"))]
    monkeypatch.setattr(cli, "entry_points", lambda group: eps if group == cli.COMMAND_GROUP else [])
    monkeypatch.setattr(cli, "app", typer.Typer())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cli.add_plugin_commands()
    err = capsys.readouterr().err
    assert "warning: command 'unbuildable' of ext_cmds_pkg2:unbuildable not loaded" in err, err
    assert "warning: command 'not-callable' of ext_cmds_pkg2:NOT_CALLABLE not loaded" in err, err
    sys.modules.pop("ext_cmds_pkg2", None)


# ---- envs that break gymnasium's API or whose TaskSpec does not fit --------------------------------------------
class BadApiEnv(gym.Env):
    """A Box env of "another package" that breaks gymnasium's API in the way ``mode`` names."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self, mode: str) -> None:
        self.mode = mode

    def reset(self, *, seed=None, options=None):
        obs = np.zeros(5 if self.mode == "wrong shape" else 4, np.float32)
        return obs if self.mode == "old reset" else (obs, {})

    def step(self, action):
        obs = np.zeros(4, np.float32)
        return (obs, 0.0, False, {}) if self.mode == "old step" else (obs, 0.0, False, False, {})


BAD_API = {
    "old reset": "reset must return (observation, info dict)",
    "wrong shape": "reset's observation has shape (5,), its observation space Box(",
    "old step": "step returns (observation, reward, terminated, truncated, info dict)",  # gymnasium's wrapper raises
}


@pytest.mark.parametrize("mode", sorted(BAD_API))
@pytest.mark.filterwarnings("ignore:.*WARN:")  # gymnasium's env checker sees the same breakage first
def test_an_env_that_breaks_the_gymnasium_api_is_refused_before_any_trial(mode, tmp_path):
    env_id = f"foreign/BadApi{mode.title().replace(' ', '')}-v0"
    gym.register(env_id, entry_point=BadApiEnv, kwargs={"mode": mode}, max_episode_steps=5)
    try:
        line = _one_line_error(["run", _experiment(tmp_path, envs=[env_id]), "--out", str(tmp_path / "run")])
    finally:
        gym.registry.pop(env_id, None)
    assert f"env '{env_id}'" in line and BAD_API[mode] in line, line
    assert not (tmp_path / "run").exists()


def _point_spec(env_id: str, **change: object) -> object:
    from pgbaselines.envs.task_spec import Box, Disc, StartRegion, StateComponent, TaskSpec

    fields = dict(env_id=env_id, robot_type="point_mass",
                  state_components=tuple(StateComponent(n, i, u) for i, (n, u) in
                                         enumerate((("x", "m"), ("y", "m"), ("v_x", "m/s"), ("v_y", "m/s")))),
                  position_names=("x", "y"), map_bounds=((-2.0, 2.0), (-2.0, 2.0)),
                  obstacles=(Box((0.0, 0.0), (0.3, 0.3)),), collision_margin=0.1, collision_shape="round",
                  start=StartRegion((-1.5, -1.5), (0.1, 0.1)), goal=Disc((1.5, 1.5), 0.3), goal_reward=1.0,
                  collision_reward=0.0, n_rays=0, observation_size=4)
    return TaskSpec(**{**fields, **change})


class SpecEnv(BadApiEnv):
    def __init__(self, spec: object) -> None:
        super().__init__("fine")
        self.task_spec = spec


ADAPTER_SPECS = {  # what the built env carries, what spec_of_config says, the line's words
    "built and declared differ": ({"goal": "moved"}, {}, "differs from its adapter's spec_of_config(config) in goal"),
    "observation size": ({"observation_size": 6}, {"observation_size": 6}, "observation_size 6, the observation "
                                                                           "space has 4 entries"),
    "index outside": ({"observation_size": 0, "n_rays": 2}, {"observation_size": 0, "n_rays": 2},
                      "TaskSpec indices last ray@5 are outside its observation of 4 entries"),
}


@pytest.mark.parametrize("case", sorted(ADAPTER_SPECS))
def test_an_adapted_envs_task_spec_that_does_not_fit_is_refused_in_one_line(case, monkeypatch, tmp_path):
    from pgbaselines.envs.task_spec import Disc

    built, declared, words = ADAPTER_SPECS[case]
    env_id = "foreign/Spec-v0"
    built = {k: (Disc((-1.0, -1.0), 0.3) if v == "moved" else v) for k, v in built.items()}
    monkeypatch.setattr(adapters_module, "_ADAPTERS", dict(adapters_module.adapters()))
    register_adapter(EnvAdapter(env_id, "an adapter whose TaskSpec does not fit", NoKnobs,
                                lambda cfg: SpecEnv(_point_spec(env_id, **built)),
                                lambda cfg: _point_spec(env_id, **declared)))
    line = _one_line_error(["run", _experiment(tmp_path, envs=[env_id]), "--out", str(tmp_path / "r")])
    assert f"env '{env_id}'" in line and words in line, line
    assert not (tmp_path / "r").exists()


def test_an_adapter_cannot_take_a_suite_id_and_a_refused_one_costs_no_other(monkeypatch):
    own = EnvAdapter("pgbaselines/CarNav-v1", "HIJACKED", NoKnobs, _adapter_build, lambda cfg: None)
    with pytest.raises(ValueError, match="the pgbaselines/ ids are the suite's own envs"):
        register_adapter(own)
    fine = EnvAdapter("foreign/Fine-v0", "a fine adapter", NoKnobs, _adapter_build, lambda cfg: None)
    point = importlib.metadata.EntryPoint(name="two", value="x:y", group=adapters_module.ENTRY_POINT_GROUP)
    monkeypatch.setattr(point.__class__, "load", lambda self: [own, fine])
    monkeypatch.setattr(adapters_module, "entry_points", lambda group: [point])
    monkeypatch.setattr(adapters_module, "_ADAPTERS", {})
    monkeypatch.setattr(adapters_module, "_LOADED", False)
    with pytest.warns(UserWarning, match="'pgbaselines/CarNav-v1' of entry point 'two = x:y'.*not registered"):
        known = adapters_module.adapters()
    assert "foreign/Fine-v0" in known and "pgbaselines/CarNav-v1" not in known


def test_an_adapter_whose_task_spec_raises_is_one_line_and_list_keeps_working(monkeypatch):
    def broken_spec(cfg: NoKnobs) -> object:
        raise KeyError("maze map")

    monkeypatch.setattr(adapters_module, "_ADAPTERS", dict(adapters_module.adapters()))
    register_adapter(EnvAdapter("foreign/BadSpec-v0", "spec raises", NoKnobs, _adapter_build, broken_spec))
    with pytest.raises(ValueError, match="env adapter 'foreign/BadSpec-v0': spec_of_config failed: KeyError"):
        adapters_module.adapter_of("foreign/BadSpec-v0").task_spec()
    listing = CliRunner().invoke(app, ["list", "--json"])
    assert listing.exit_code == 0, listing.output
    import json

    notes = json.loads(listing.output)["env_notes"]
    assert notes["foreign/BadSpec-v0"]["TaskSpec (RL info)"].startswith("error: env adapter 'foreign/BadSpec-v0'")
    assert notes["pgbaselines/CarNav-v1"]["TaskSpec (RL info)"].startswith("car;")


def test_a_baseline_name_that_is_not_one_folder_name_is_refused():
    class Escape(Baseline):
        pass

    for name in ("../escape", "sub/dir", ".hidden"):
        with pytest.raises(ValueError, match="is not a valid name"):
            registry_module.register_baseline(name)(Escape)


def test_the_v_oc_coverage_probe_runs_on_an_adapter_only_id(monkeypatch):
    from pgbaselines.baselines.oc.coverage import probe_states

    env_id = "foreign/Probe-v0"
    spec = _point_spec(env_id)
    monkeypatch.setattr(adapters_module, "_ADAPTERS", dict(adapters_module.adapters()))
    register_adapter(EnvAdapter(env_id, "an adapted env gymnasium does not know", NoKnobs,
                                lambda cfg: gym.wrappers.TimeLimit(SpecEnv(spec), 5), lambda cfg: spec))
    assert env_id not in gym.registry
    states = probe_states(spec, (0, 1), episodes=2, sigma=1.0)
    assert states is not None and states.shape == (2 * 5, 2)  # reset + 4 non-final steps, per episode


def test_a_warning_on_the_command_line_is_one_line():
    from pgbaselines.cli import _warning_line

    text = _warning_line(UserWarning("entry point x\n  not loaded"), UserWarning, "f.py", 3, "_discover()")
    assert text == "warning: entry point x not loaded\n"


def test_show_env_random_episodes_refuses_what_run_refuses_in_one_line(foreign_envs):
    line = _one_line_error(["show-env", "foreign/DictObs-v0", "--random-episodes", "3"])
    assert "observation space Dict(" in line and "flatten it" in line, line
