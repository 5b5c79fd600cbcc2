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
