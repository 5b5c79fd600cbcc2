"""docs/architecture.md names every module, package and baseline hook that exists, and nothing
that does not: a new module fails here until the document says what it holds."""

from __future__ import annotations

import re
from pathlib import Path

from pgbaselines.baselines.base import Baseline
from pgbaselines.baselines.registry import ENTRY_POINT_GROUP
from pgbaselines.cli import COMMAND_GROUP

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "architecture.md"
FOLDERS = ("pgbaselines",)


def _modules() -> set[str]:
    """Every module as its path under ``src/`` (``pgbaselines/envs/geometry.py``), every package as
    its folder (``pgbaselines/baselines/oc/``)."""
    out = set()
    for folder in FOLDERS:
        for path in (ROOT / "src" / folder).rglob("*.py"):
            rel = path.relative_to(ROOT / "src")
            out.add(f"{rel.parent.as_posix()}/" if path.name == "__init__.py" else rel.as_posix())
    return out


def _named(text: str) -> set[str]:
    """The module and package paths the document names in backticks (``pkg/__init__.py`` is the
    package ``pkg/``)."""
    return {name.removesuffix("__init__.py") for name in re.findall(r"`([^`\s]+)`", text)
            if name.split("/", 1)[0] in FOLDERS and (name.endswith(".py") or name.endswith("/"))}


TEXT = DOC.read_text(encoding="utf-8")


def test_every_module_is_named():
    missing = sorted(_modules() - _named(TEXT))
    assert not missing, ("docs/architecture.md does not name these modules; add a row "
                         "| `path` | what it holds | under 'Every module': " + ", ".join(missing))


def test_every_named_module_exists():
    stale = sorted(_named(TEXT) - _modules())
    assert not stale, "docs/architecture.md names modules that do not exist: " + ", ".join(stale)


def test_every_baseline_hook_is_named():
    hooks = {name for name in {*vars(Baseline), *Baseline.__annotations__} if not name.startswith("_")}
    missing = sorted(h for h in hooks if f"`{h}" not in TEXT)
    assert not missing, "docs/architecture.md's hook table does not name these Baseline members: " + ", ".join(missing)


def test_the_entry_point_groups_are_named():
    for group in (ENTRY_POINT_GROUP, COMMAND_GROUP):
        assert f"`{group}`" in TEXT, group


def test_the_checks_see_what_they_check():
    assert "pgbaselines/envs/geometry.py" in _modules() and "pgbaselines/baselines/oc/" in _modules()
    assert _named("`pgbaselines/x.py`, `run/y.py`, `pgbaselines/oc/`, `pgbaselines`, `pgbaselines/__init__.py`") == {
        "pgbaselines/x.py", "pgbaselines/oc/", "pgbaselines/"}
