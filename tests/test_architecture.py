"""The package's shape: imports only go down the layers of docs/architecture.md, no import
cycles, no private attributes of other libraries' objects (simpy, torch, numpy, ...), small
modules and functions, a reason for every function-level import.

Every ``import`` statement is read from the source (function-level ones included, and those
under ``if TYPE_CHECKING``), so a lazy import cannot hide an upward dependency; a dynamic
import (``importlib.import_module``) would, so there is none. Each check is a function of a
package folder, and the last tests run every check on a small package that breaks its rule:
a check that stops finding what it is for fails there.
"""

from __future__ import annotations

import ast
import re
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "rarrl_des"
DOC = ROOT / "docs" / "architecture.md"
#: Largest module and function (lines) without a stated reason.
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 60
#: A function longer than MAX_FUNCTION_LINES says why before its first statement:
#: ``# long: <reason>``.
LONG_MARK = re.compile(r"#\s*long:\s*\S")


#: Private attributes of simpy, torch and numpy objects (flagged on anything but self/cls).
FOREIGN_PRIVATE = {"_queue", "_ok", "_value", "_defused", "_eid", "_now", "_active_proc",
                   "_generator", "_target", "_version", "_parameters", "_modules", "_buffers",
                   "_grad", "_cdata", "_bit_generator"}
#: Private attributes of other libraries read on purpose: (file in the package, name) -> why.
ALLOWED_PRIVATE = {
    ("_pool.py", "_processes"): "ProcessPoolExecutor can end running workers only from Python "
    "3.14 (terminate_workers, used there); read defensively, getattr with a default",
}
#: Underscore names that are documented public API (``os._exit``; the namedtuple methods).
PUBLIC_UNDERSCORE = {"_exit", "_replace", "_asdict", "_fields", "_make"}
#: What ``sim`` may import besides itself and the standard library (docs/architecture.md).
SIM_THIRD_PARTY = {"simpy", "numpy"}
#: What ``report`` (a pure writer) may import of the package (docs/architecture.md).
REPORT_IMPORTS = {"report", "metrics", "_io", "errors"}


def read_layers(text: str) -> list[list[str]]:
    """The layer block of docs/architecture.md: one list of units per line, bottom first."""
    block = text.split("<!-- layers:", 1)[1].split("```text", 1)[1].split("```", 1)[0]
    return [line.split() for line in block.strip().splitlines() if line.strip()]


def modules_of(package: Path) -> dict[str, Path]:
    """Dotted module name (relative to the package; the root is ``__init__``) -> file."""
    out = {}
    for p in sorted(package.rglob("*.py")):
        parts = list(p.relative_to(package).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts) or "__init__"] = p
    return out


def unit(name: str) -> str:
    """The layer unit of a module: its first component (``sim.world`` -> ``sim``)."""
    return name.split(".", 1)[0]


def package_imports(path: Path, module: str, modules: dict[str, Path],
                    package: str) -> list[tuple[str, int]]:
    """(module of the package, line) for every import in ``path`` (``__init__``: the root)."""
    base = [] if module == "__init__" else module.split(".")
    if path.name != "__init__.py":
        base = base[:-1]
    prefix = package + "."
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == package or a.name.startswith(prefix):
                    found.append((a.name.removeprefix(prefix) if a.name != package
                                  else "__init__", node.lineno))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base[: len(base) - node.level + 1]
                target = ".".join(anchor + ([node.module] if node.module else []))
            elif node.module == package or (node.module or "").startswith(prefix):
                target = node.module.removeprefix(prefix) if node.module != package else ""
            else:
                continue
            names = [f"{target}.{a.name}" if target else a.name for a in node.names]
            subs = [(n, node.lineno) for n in names if n in modules]
            if len(subs) < len(names):  # ``from pkg import name``: pkg itself
                found.append((target or "__init__", node.lineno))
            found += subs  # ``from pkg import sub``: the submodule
    return found


def upward_imports(modules: dict[str, Path], layers: list[list[str]], where: Path) -> list[str]:
    def layer(u: str) -> tuple[int, int] | None:  # (line, position in it); None: in no layer
        return next(((i, line.index(u)) for i, line in enumerate(layers) if u in line), None)

    bad = []
    for mod, path in modules.items():
        if mod == "__init__":
            continue  # the package root re-exports the public API
        src = layer(unit(mod))
        if src is None:
            continue  # test_every_module_belongs_to_a_documented_layer says so
        for target, line in package_imports(path, mod, modules, where.name):
            at = f"{path.relative_to(where.parent)}:{line}"
            if target == "__init__":
                if unit(mod) not in ("api", "cli"):
                    bad.append(f"{at} ({unit(mod)}) imports the package root (only api and "
                               "cli may: it re-exports the api)")
                continue
            if unit(target) == unit(mod):
                continue
            dst = layer(unit(target))
            foundation_left = dst is not None and src[0] == dst[0] <= 1 and dst[1] < src[1]
            if dst is None or not (dst[0] < src[0] or foundation_left):
                how = "in no layer" if dst is None else "sideways" if dst[0] == src[0] else "upward"
                bad.append(f"{at} ({unit(mod)}) imports {where.name}.{target} ({unit(target)}): "
                           f"{how}, not below it in {DOC.name}")
    return bad


def import_cycles(modules: dict[str, Path], where: Path) -> list[str]:
    """Every cycle of imports between modules, each edge with its file:line."""
    edges: dict[str, dict[str, int]] = {m: {} for m in modules}
    for mod, path in modules.items():
        for target, line in package_imports(path, mod, modules, where.name):
            own_package = mod.startswith(target + ".")  # its __init__ re-exports: no cycle
            if target in modules and target not in (mod, "__init__") and not own_package:
                edges[mod].setdefault(target, line)
    state: dict[str, str] = {}
    cycles = []

    def visit(n: str, stack: list[str]) -> None:
        state[n] = "open"
        for m in sorted(edges[n]):
            if state.get(m) == "open":
                loop = stack[stack.index(m):] + [m]
                cycles.append("import cycle: " + "; ".join(
                    f"{modules[a].relative_to(where.parent)}:{edges[a][b]} imports {b}"
                    for a, b in zip(loop, loop[1:], strict=False)))
            elif m not in state:
                visit(m, stack + [m])
        state[n] = "done"

    for n in sorted(edges):
        if n not in state:
            visit(n, [n])
    return cycles


def private_attributes(modules: dict[str, Path], where: Path) -> list[str]:
    """``x._name`` (or ``getattr(x, "_name")``) of an object that is not ours: a name in
    FOREIGN_PRIVATE on anything but ``self``/``cls``, or one the package never defines."""
    trees = {p: ast.parse(p.read_text()) for p in modules.values()}
    ours = set(PUBLIC_UNDERSCORE)
    for tree in trees.values():
        for n in ast.walk(tree):
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                ours.add(n.name)
            elif isinstance(n, ast.Attribute) and isinstance(n.ctx, ast.Store):
                ours.add(n.attr)
            elif isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store):
                ours.add(n.id)
            elif isinstance(n, ast.Assign) and any(getattr(t, "id", "") == "__slots__"
                                                   for t in n.targets):
                ours |= {c.value for c in ast.walk(n.value) if isinstance(c, ast.Constant)}
            elif isinstance(n, ast.alias):
                ours.add(n.asname or n.name.split(".")[-1])
            elif isinstance(n, ast.arg):
                ours.add(n.arg)
    bad = []
    for path, tree in trees.items():
        for n in ast.walk(tree):
            if isinstance(n, (ast.Import, ast.ImportFrom)):
                names = ([a.name for a in n.names] if isinstance(n, ast.Import) else
                         [] if n.level or unit(n.module) == where.name else
                         [n.module] + [a.name for a in n.names])
                if any(part.startswith("_") and not part.startswith("__")
                       for x in names for part in x.split(".")):
                    bad.append(f"{path.relative_to(where.parent)}:{n.lineno}: "
                               f"{ast.unparse(n)}: a private module or name")
                continue
            if isinstance(n, ast.Attribute):
                obj, name = n.value, n.attr
            elif (isinstance(n, ast.Call) and isinstance(n.func, ast.Name)
                  and n.func.id in ("getattr", "setattr", "hasattr", "delattr") and len(n.args) > 1
                  and isinstance(n.args[1], ast.Constant) and isinstance(n.args[1].value, str)):
                obj, name = n.args[0], n.args[1].value
            else:
                continue
            if not name.startswith("_") or name.startswith("__"):
                continue
            mine = isinstance(obj, ast.Name) and obj.id in ("self", "cls")
            allowed = (path.relative_to(where).as_posix(), name) in ALLOWED_PRIVATE
            if not allowed and ((name in FOREIGN_PRIVATE and not mine) or name not in ours):
                bad.append(f"{path.relative_to(where.parent)}:{n.lineno}: {ast.unparse(n)}: "
                           f"private attribute {name} of an object that is not the package's")
    return bad


def big_modules(modules: dict[str, Path], where: Path) -> list[str]:
    return [f"{p.relative_to(where.parent)}: {n} lines (at most {MAX_MODULE_LINES})"
            for p in modules.values() if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES]


def long_functions(modules: dict[str, Path], where: Path) -> list[str]:
    """Functions over MAX_FUNCTION_LINES without ``# long: <reason>`` before their first
    statement (on the ``def`` line or between it and the docstring or first statement)."""
    bad = []
    for path in modules.values():
        lines = path.read_text().splitlines()
        for node in ast.walk(ast.parse("\n".join(lines))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                head = "\n".join(lines[node.lineno - 1: node.body[0].lineno - 1])
                if n > MAX_FUNCTION_LINES and not LONG_MARK.search(head):
                    bad.append(f"{path.relative_to(where.parent)}:{node.lineno} {node.name}: "
                               f"{n} lines (at most {MAX_FUNCTION_LINES} without a first body "
                               "line '# long: <reason>')")
    return bad


def unexplained_function_imports(modules: dict[str, Path], where: Path) -> list[str]:
    """Imports inside a function with no reason: a comment on the import line, or on the
    nearest line above the block of imports it belongs to."""
    bad = []
    for path in modules.values():
        lines = path.read_text().splitlines()
        for fn in ast.walk(ast.parse("\n".join(lines))):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                if not isinstance(node, (ast.Import, ast.ImportFrom)):
                    continue
                i = node.lineno - 1
                if "#" in lines[i]:
                    continue
                j = i - 1
                while j > fn.lineno - 1 and (not lines[j].strip()
                                             or re.match(r"\s*(from|import)\s", lines[j])):
                    j -= 1
                if not lines[j].strip().startswith("#"):
                    bad.append(f"{path.relative_to(where.parent)}:{node.lineno} {fn.name}: "
                               f"'{lines[i].strip()}' inside a function with no reason comment "
                               "(move it to the module, or say why it is lazy)")
    return bad


def dynamic_imports(modules: dict[str, Path], where: Path) -> list[str]:
    bad = []
    for path in modules.values():
        for n in ast.walk(ast.parse(path.read_text())):
            name = ast.unparse(n.func) if isinstance(n, ast.Call) else ""
            if name in ("__import__", "importlib.import_module", "import_module"):
                bad.append(f"{path.relative_to(where.parent)}:{n.lineno}: {name}(...) hides a "
                           "dependency from this test: import the module by name")
    return bad


def imports_outside(modules: dict[str, Path], where: Path, of_unit: str,
                    third_party: set[str] | None = None,
                    internal: set[str] | None = None) -> list[str]:
    """Imports of ``of_unit``'s modules beyond the allowed third-party packages (besides the
    standard library) or the allowed units of the package."""
    bad = []
    for mod, path in modules.items():
        if unit(mod) != of_unit:
            continue
        at = path.relative_to(where.parent)
        if third_party is not None:
            for n in ast.walk(ast.parse(path.read_text())):
                names = ([a.name for a in n.names] if isinstance(n, ast.Import) else
                         [n.module] if isinstance(n, ast.ImportFrom) and not n.level else [])
                for top in {x.split(".")[0] for x in names if x}:
                    ok = {where.name, "__future__"} | third_party | set(sys.stdlib_module_names)
                    if top not in ok:
                        bad.append(f"{at}:{n.lineno}: {of_unit} imports {top}")
        if internal is not None:
            for target, line in package_imports(path, mod, modules, where.name):
                if unit(target) not in internal:
                    bad.append(f"{at}:{line}: {of_unit} imports {where.name}.{target}")
    return bad


LAYERS = read_layers(DOC.read_text())
MODULES = modules_of(PACKAGE)


def test_every_module_belongs_to_a_documented_layer():
    units = {unit(m) for m in MODULES if m != "__init__"}
    missing = sorted(u for u in units if not any(u in line for line in LAYERS))
    assert not missing, f"units in no layer of {DOC.name}: {missing}"


@pytest.mark.parametrize("layer_line", range(len(LAYERS)))
def test_documented_layers_exist(layer_line):
    for u in LAYERS[layer_line]:
        assert any(unit(m) == u for m in MODULES), f"layer {u} has no module"


@pytest.mark.parametrize("check", [upward_imports, import_cycles, private_attributes, big_modules,
                                   long_functions, unexplained_function_imports, dynamic_imports])
def test_the_package_keeps_the_rule(check):
    args = (MODULES, LAYERS, PACKAGE) if check is upward_imports else (MODULES, PACKAGE)
    bad = check(*args)
    assert not bad, "\n".join(bad)


def test_sim_imports_only_simpy_numpy_and_the_standard_library():
    bad = imports_outside(MODULES, PACKAGE, "sim", third_party=SIM_THIRD_PARTY)
    assert not bad, "\n".join(bad)


def test_report_imports_only_metrics_io_and_errors():
    bad = imports_outside(MODULES, PACKAGE, "report", internal=REPORT_IMPORTS)
    assert not bad, "\n".join(bad)


# --- each check finds what breaks its rule -------------------------------------------------

_BROKEN = {
    "__init__.py": "",
    "errors.py": "",
    "low/__init__.py": "from .. import errors, __version__\n",
    "low/a.py": """
        import torch
        from numpy._core import multiarray

        def f(env, sd):
            from ..high import b
            import os  # (lazy: a reason)
            import json
            return env._queue, getattr(sd, "_version"), env.simpy_thing._foreign, os, json
        """,
    "high/__init__.py": "",
    "high/b.py": "from . import c\nimport importlib\nmod = importlib.import_module('x')\n",
    "high/c.py": "from .b import mod\n\ndef g():\n" + "    x = 1\n" * 70 + "    return x\n"
                 "\ndef h():\n    # long: a table, one line per case\n" + "    x = 1\n" * 70,
    "high/d.py": "from ..low import a\n" + "y = 1\n" * (MAX_MODULE_LINES + 1),
}


@pytest.fixture
def broken(tmp_path):
    pkg = tmp_path / "pkg"
    for name, text in _BROKEN.items():
        (pkg / name).parent.mkdir(parents=True, exist_ok=True)
        (pkg / name).write_text(textwrap.dedent(text))
    return modules_of(pkg), pkg


def test_the_checks_find_what_breaks_their_rule(broken):
    mods, pkg = broken
    layers = [["errors"], ["low"], ["high"]]
    assert upward_imports(mods, layers, pkg) == [
        "pkg/low/__init__.py:1 (low) imports the package root (only api and cli may: it "
        "re-exports the api)",
        "pkg/low/a.py:6 (low) imports pkg.high.b (high): upward, not below it in architecture.md"]
    assert import_cycles(mods, pkg) == [
        "import cycle: pkg/high/b.py:1 imports high.c; pkg/high/c.py:1 imports high.b"]
    priv = private_attributes(mods, pkg)
    assert [p.split(": ")[0] for p in priv] == ["pkg/low/a.py:3"] + ["pkg/low/a.py:9"] * 3
    assert "numpy._core" in priv[0] and "env._queue" in priv[1]
    assert big_modules(mods, pkg) == [f"pkg/high/d.py: {MAX_MODULE_LINES + 2} lines (at most {MAX_MODULE_LINES})"]
    assert [x.split(":")[:2] for x in long_functions(mods, pkg)] == [["pkg/high/c.py", "3 g"]]
    assert [x.split(" ")[0] for x in unexplained_function_imports(mods, pkg)] == [
        "pkg/low/a.py:6", "pkg/low/a.py:8"]
    assert dynamic_imports(mods, pkg)[0].startswith("pkg/high/b.py:3: importlib.import_module")
    assert imports_outside(mods, pkg, "low", third_party={"numpy"}) == [
        "pkg/low/a.py:2: low imports torch"]
    assert imports_outside(mods, pkg, "high", internal={"high"}) == [
        "pkg/high/d.py:1: high imports pkg.low.a"]
