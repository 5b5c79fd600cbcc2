"""The layout rules of the package, checked on the source: imports flow core → {nn, envs} →
baselines → benchmark only (core imports none of them; nn and envs import only core, not each
other; baselines never import the suite; nn's third-party imports are torch and numpy alone), no
import circle between modules (counting imports inside functions and under TYPE_CHECKING), the
suite imports no specific baseline's module, and no module imports another module's private
(``_``-prefixed) name. A function's branching is capped by ruff's mccabe rule (C901 in
pyproject.toml), not a module's length; a module past ``SOFT_MODULE_LINES`` is named in a warning
(one job per module is the rule; length is only a hint of two)."""

from __future__ import annotations

import ast
import sys
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"src/pgbaselines": "pgbaselines"}


def _modules() -> dict[str, Path]:
    out = {}
    for folder, prefix in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([prefix, *parts])] = path
    return out


MODULES = _modules()
SOFT_MODULE_LINES = 600


def _layer(module: str) -> str:
    if module.startswith("pgbaselines.core"):
        return "core"
    if module.startswith("pgbaselines.nn"):
        return "nn"
    if module.startswith("pgbaselines.envs"):
        return "envs"
    if module.startswith("pgbaselines.baselines"):
        return "baselines"
    return "benchmark"


def _from_base(module: str, path: Path, node: ast.ImportFrom) -> str:
    """The absolute module a ``from … import`` names (relative imports resolved)."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    base = node.module or ""
    if node.level:
        anchor = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
        base = f"{anchor}.{base}" if base else anchor
    return base


def _imports(module: str, path: Path) -> set[str]:
    """The pgbaselines modules ``module`` imports anywhere in its body (absolute and relative)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _from_base(module, path, node)
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        for name in names:
            while name and name not in MODULES:
                name = name.rpartition(".")[0]
            if name and name != module:
                found.add(name)
    return found


GRAPH = {m: _imports(m, p) for m, p in MODULES.items()}


def test_imports_flow_envs_to_baselines_to_benchmark():
    allowed = {"core": {"core"}, "nn": {"core", "nn"}, "envs": {"core", "envs"},
               "baselines": {"core", "nn", "envs", "baselines"},
               "benchmark": {"core", "nn", "envs", "baselines", "benchmark"}}
    wrong = [(m, d) for m, deps in GRAPH.items() for d in deps if _layer(d) not in allowed[_layer(m)]]
    assert not wrong, wrong


NN_THIRD_PARTY = {"torch", "numpy"}


def _third_party(path: Path) -> set[str]:
    """The top-level packages outside the standard library and ``pgbaselines`` that a module imports."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found |= {a.name.partition(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            found.add(node.module.partition(".")[0])
    return found - set(sys.stdlib_module_names) - {"__future__", "pgbaselines"}


def test_the_stacked_network_toolkit_needs_torch_and_numpy_only():
    """``pgbaselines.nn`` sits below the baselines and the engine alike: no SB3, gymnasium or
    harness, so that both can share it."""
    wrong = {m: sorted(_third_party(p) - NN_THIRD_PARTY) for m, p in MODULES.items() if _layer(m) == "nn"}
    assert any(_layer(m) == "nn" for m in MODULES)
    assert not any(wrong.values()), wrong


def test_the_suite_imports_no_specific_baseline():
    interface = {"pgbaselines.baselines", "pgbaselines.baselines.base", "pgbaselines.baselines.batch",
                 "pgbaselines.baselines.registry", "pgbaselines.baselines.figures", "pgbaselines.baselines.estimators"}
    wrong = [(m, d) for m, deps in GRAPH.items() if _layer(m) == "benchmark"
             for d in deps if _layer(d) == "baselines" and d not in interface]
    assert not wrong, wrong


def test_no_import_circle():
    # a package importing its own submodules (re-exports in __init__) is not a circle of modules
    edges = {m: {d for d in deps if not m.startswith(d + ".") and not d.startswith(m + ".")}
             for m, deps in GRAPH.items()}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(edges[m]):
            if state.get(d) == 1:
                pytest.fail("import circle: " + " → ".join([*stack[stack.index(d):], d]))
            if d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m)


def _private_imports(module: str, path: Path) -> list[str]:
    """``from x import _name`` (or ``import x._mod``) of ``module`` where ``_name`` belongs to another
    module: a private name is its own module's business; a package may import its own private
    submodules (``from ._stacked import …`` is the package naming a part of itself, not a private
    name of another module)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            base = _from_base(module, path, node)
            if not base.startswith("pgbaselines"):
                continue
            for alias in node.names:
                target = f"{base}.{alias.name}"
                # a private submodule of a package, imported from inside that package
                own_part = target in MODULES and (module == base or module.startswith(base + "."))
                if alias.name.startswith("_") and not alias.name.startswith("__") and not own_part:
                    where = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
                    found.append(f"{where}:{node.lineno}: from {base} import {alias.name}")
    return found


def test_no_private_name_imported_across_modules():
    found = [line for m, p in MODULES.items() for line in _private_imports(m, p)]
    assert not found, "\n".join(found)


def test_the_private_name_check_sees_imports(tmp_path):
    cases = {"from pgbaselines.run.cell import _check_value": True, "from .cell import _check_value": True,
             "from ..core.config_tools import _hints": True, "from pgbaselines.run.cell import check_value": False,
             "from .cell import __all__": False, "from numpy import _core": False}
    path = tmp_path / "cells.py"
    for text, private in cases.items():
        path.write_text(text + "\n")
        assert bool(_private_imports("pgbaselines.run.cells", path)) is private, text


# ---- one write path: every file the suite writes goes through core/atomic_io.py ----------------
WRITE_PATH = ROOT / "src" / "pgbaselines" / "core" / "atomic_io.py"
WRITE_MODES = set("wax+")
# calls that write, move or delete files: attribute names (on any object) and module functions
WRITING_METHODS = {"write_text", "write_bytes", "mkdir", "touch", "symlink_to", "hardlink_to", "unlink", "rmdir",
                   "rename"}
WRITING_FUNCTIONS = {
    "os": {"replace", "rename", "renames", "remove", "unlink", "mkdir", "makedirs", "open", "rmdir", "symlink",
           "link", "truncate", "removedirs"},
    "shutil": {"copy", "copy2", "copyfile", "copytree", "move", "rmtree", "copyfileobj"},
    "tempfile": {"mkdtemp", "mkstemp", "NamedTemporaryFile"},
    "np": {"save", "savez", "savez_compressed", "savetxt"},
    "numpy": {"save", "savez", "savez_compressed", "savetxt"},
}
IN_MEMORY = ("buffer", "archive_bytes")  # names of io.BytesIO/StringIO targets, written by the helper


def _mode_of(call: ast.Call, position: int) -> str | None:
    for kw in call.keywords:
        if kw.arg == "mode" and isinstance(kw.value, ast.Constant):
            return str(kw.value.value)
    if len(call.args) > position and isinstance(call.args[position], ast.Constant):
        return str(call.args[position].value)
    return None


def _to_memory(call: ast.Call, position: int = 0) -> bool:
    return len(call.args) > position and isinstance(call.args[position], ast.Name) and \
        call.args[position].id in IN_MEMORY


def _writes(call: ast.Call) -> str | None:
    """What a call writes outside the helper, or None."""
    func = call.func
    if isinstance(func, ast.Name):
        if func.id == "open" and WRITE_MODES & set(_mode_of(call, 1) or "r"):
            return "open() for writing"
        if func.id in ("FileLock", "SoftFileLock"):
            return "a lock file outside locked_file"
        return None
    if not isinstance(func, ast.Attribute):
        return None
    owner = func.value.id if isinstance(func.value, ast.Name) else None
    if owner in WRITING_FUNCTIONS and func.attr in WRITING_FUNCTIONS[owner]:
        if owner in ("np", "numpy") and _to_memory(call):
            return None
        return f"{owner}.{func.attr}"
    if owner in ("th", "torch") and func.attr == "save" and not _to_memory(call, 1):
        return f"{owner}.save to a file"
    if func.attr in WRITING_METHODS and (func.attr != "rename" or call.args):  # not pandas' rename(columns=…)
        return f".{func.attr}()"
    if func.attr == "open" and WRITE_MODES & set(_mode_of(call, 0) or "r"):
        return ".open() for writing"
    if func.attr in ("savefig", "to_csv", "to_parquet", "to_json") and call.args and not _to_memory(call):
        return f".{func.attr}() to a file"
    return None


def test_every_write_goes_through_the_one_write_path():
    """Atomic, link-refusing, orphan-safe writes live in core/atomic_io.py; any other code that
    writes, moves or deletes a file itself fails here."""
    found = []
    for path in MODULES.values():
        if path == WRITE_PATH:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call) and (what := _writes(node)):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {what}")
    assert not found, "\n".join(found)


def test_the_write_path_check_sees_writes():
    samples = ['open(p, "w")', 'p.open("a")', "p.write_text('x')", "os.replace(a, b)", "shutil.rmtree(p)",
               "fig.savefig(path)", "np.save(path, a)", "th.save(state, path)", "p.mkdir()", "FileLock(p)"]
    for text in samples:
        assert _writes(ast.parse(text).body[0].value), text
    for text in ['open(p)', 'p.open()', "fig.savefig(buffer, format='png')", "np.savez(buffer, a=a)",
                 "th.save(state, buffer)", "s.replace('a', 'b')"]:
        assert _writes(ast.parse(text).body[0].value) is None, text



def _long_modules(limit: int) -> dict[str, int]:
    lines = {m: len(p.read_text(encoding="utf-8").splitlines()) for m, p in MODULES.items()}
    return {m: n for m, n in lines.items() if n > limit}


def test_long_modules_are_named_not_refused():
    assert set(_long_modules(0)) == {m for m, p in MODULES.items() if p.read_text(encoding="utf-8").strip()}
    for module, lines in sorted(_long_modules(SOFT_MODULE_LINES).items()):
        warnings.warn(f"{module}: {lines} lines > {SOFT_MODULE_LINES}: does it hold two jobs?", stacklevel=1)
