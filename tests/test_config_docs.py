"""Config keys are documented in one place, the field's metadata (``doc_field``), which
``pgbaselines list`` reads; the docs never enter a config's value, so digests do not move."""

from __future__ import annotations

import ast
import dataclasses
import importlib
from pathlib import Path

import pytest

from pgbaselines.core.config_tools import config_to_dict, describe_fields, doc_field
from pgbaselines.run.trial_config import EvalConfig, PPOConfig, TrialConfig

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"src/pgbaselines": "pgbaselines"}
# config dataclasses whose names do not end in "Config": the experiment file's (its top-level keys,
# [[claim]], [[excluded_seeds]], [sweep] points, [tune] and its search space) and the calibration plan's
OTHER_CONFIGS = {"Experiment", "DocumentKeys", "Claim", "ExcludedSeeds", "SweepPoint", "TuneSpec", "Param",
                 "CalibrationPlan", "EnvTarget", "Candidate"}


def _config_classes() -> list[tuple[str, str]]:
    """(module, class) of every dataclass the suite reads from a config (named ``*Config``, or
    in ``OTHER_CONFIGS``), found in the source so that a new module cannot be missed."""
    out = []
    for folder, prefix in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            module = ".".join([prefix, *(parts[:-1] if parts[-1] == "__init__" else parts)])
            for node in ast.parse(path.read_text(encoding="utf-8")).body:
                if isinstance(node, ast.ClassDef) and (node.name.endswith("Config") or node.name in OTHER_CONFIGS):
                    out.append((module, node.name))
    return out


CONFIG_CLASSES = _config_classes()


def test_the_config_classes_are_found():
    names = {name for _, name in CONFIG_CLASSES}
    assert {"PPOConfig", "EvalConfig", "TrialConfig", "Experiment", "CarNavConfig", "OCBaselineConfig",
            "OCConfig", "SteinConfig", "QPropConfig", "ValueConfig"} <= names
    assert OTHER_CONFIGS <= names  # each one found where it is defined


@pytest.mark.parametrize(("module", "name"), CONFIG_CLASSES, ids=[n for _, n in CONFIG_CLASSES])
def test_every_config_field_has_a_doc(module: str, name: str):
    cls = getattr(importlib.import_module(module), name)
    assert dataclasses.is_dataclass(cls), f"{module}.{name} is not a dataclass"
    undocumented = [f.name for f in dataclasses.fields(cls) if not str(f.metadata.get("doc", "")).strip()]
    assert not undocumented, f"{module}.{name}: give these fields doc_field(default, 'meaning [unit]'): {undocumented}"


def test_describe_fields_reads_the_metadata_and_nothing_else():
    @dataclasses.dataclass(frozen=True)
    class Sample:
        width: float = doc_field(2.5, "[m] lane width")
        commented: int = 3  # a comment is not a doc

    rows = {name: (type_, default, doc) for name, type_, default, doc in describe_fields(Sample)}
    assert rows == {"width": ("float", 2.5, "[m] lane width"), "commented": ("int", 3, "")}


def test_doc_field_refuses_an_empty_doc_and_keeps_field_options():
    with pytest.raises(TypeError, match="needs a doc"):
        doc_field(1, "  ")
    f = doc_field(doc="a list", factory=list, repr=False, unit="m")
    assert f.default_factory is list and f.repr is False and dict(f.metadata) == {"doc": "a list", "unit": "m"}


def test_docs_do_not_enter_config_values_or_digests():
    trial = TrialConfig(experiment="pin", env_id="pgbaselines/CarNav-v1", baseline="vpi", seed=0, iterations=1,
                        ppo=PPOConfig(), eval=EvalConfig())
    # the same fields with other docs: the same dict, the same digest
    redoc = dataclasses.make_dataclass(
        "PPOConfig", [(f.name, f.type, doc_field(f.default, f"other {f.name}")) for f in dataclasses.fields(PPOConfig)],
        frozen=True)
    assert config_to_dict(redoc()) == config_to_dict(PPOConfig())
    assert dataclasses.replace(trial, ppo=redoc()).digest() == trial.digest()  # type: ignore[arg-type]


# The digests of default trials as main computed them before the configs carried docs; a change
# here is a changed trial, which must be versioned (``trial_config._DIGEST_NEUTRAL``), not silent.
# The oc trials changed with V_oc's doom head (``FitConfig.doom_head``, on by default).
PINNED_DIGESTS = {
    ("pgbaselines/CarNav-v1", "oc"): "223089c70029adfe",
    ("pgbaselines/CarNav-v1", "qprop"): "8c1b96fe0a9ff2de",
    ("pgbaselines/CarNav-v1", "stein"): "d97e7c90d07a6cb8",
    ("pgbaselines/CarNav-v1", "vpi"): "ad7e274742e93441",
    ("pgbaselines/QuadTrap-v1", "oc"): "d274fb28b109472b",
    ("pgbaselines/QuadTrap-v1", "qprop"): "c49b48955c0a7698",
    ("pgbaselines/QuadTrap-v1", "stein"): "2d0b4375ffbae4b8",
    ("pgbaselines/QuadTrap-v1", "vpi"): "f09877b984213d55",
    ("pgbaselines/HighwayNav-v1", "oc"): "9aff27b88fdfd9a2",
    ("pgbaselines/HighwayNav-v1", "qprop"): "9b06bc9cfb47990f",
    ("pgbaselines/HighwayNav-v1", "stein"): "dd0464747ed9c4bb",
    ("pgbaselines/HighwayNav-v1", "vpi"): "b16b936026a9c925",
}


@pytest.mark.parametrize(("env_id", "baseline"), sorted(PINNED_DIGESTS))
def test_default_trial_digests_are_pinned(env_id: str, baseline: str):
    trial = TrialConfig(experiment="pin", env_id=env_id, baseline=baseline, seed=0, iterations=1,
                        ppo=PPOConfig(), eval=EvalConfig())
    assert trial.digest() == PINNED_DIGESTS[env_id, baseline]
