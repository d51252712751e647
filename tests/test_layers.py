"""The house (issue 30 item 7; ../DESIGN.md "Layers"): the import graph of the ``acevis`` package,
built statically (``ast`` over every module, nothing imported), keeps its layers.

Every import is counted with where it runs:

- ``module``: at import time (the module body, a class body, an ``if``/``try`` at top level);
- ``function``: inside a function or lambda (runs when called);
- ``lazy``: a string constant that names an acevis module (``importlib.import_module(NAME)``
  behind a lazy ``__getattr__`` map or a registry);
- ``typing``: under ``if TYPE_CHECKING:`` (never runs).

What must hold:

1. Module-level imports form no cycle (a cycle there is an import-order bug waiting to happen).
2. Module- and function-level imports together form no cycle either (a circle between two modules
   means one of them holds what both need), nor do they with the ``typing`` imports added (a type
   one module needs from another that imports it lives apart from both: ``acevis.sim.objects``,
   ``acevis.train.datagen_config``). Only ``lazy`` registries are left out: the policy and bench
   registries name their submodules as strings, and those import the registry to register.
3. The layers of DESIGN.md (data flows down, never up), for every kind of import, ``typing``
   included: each layer imports only the layers of :data:`MAY_IMPORT`. In words:

   - ``acevis.config`` (ConfigError, check_range, the typed option parsers) imports nothing from
     acevis: it is the dependency-free base every layer may use;
   - ``acevis.core`` imports only core and the base: never sim, record, bag readers, sources,
     eval, train, viewer, bench, commands or cli;
   - ``acevis.sim`` and ``acevis.record`` import only core and the base (record also
     ``acevis.provenance``); neither imports the other;
   - ``acevis.bag`` (recorded ROS 2 sessions, a source beside sim) builds on record (the MCAP
     scanner, the record format) and core; record never imports bag, sim and bag never each other;
   - ``acevis.sources`` (the source registry) sits above core, sim, record and bag;
   - ``acevis.executors`` (the process pool / Ray executors) imports only the base, so eval and
     train share it without borrowing from each other;
   - ``acevis.eval`` and ``acevis.train`` are peers: neither imports the other, except that train
     uses eval's statistics (``acevis.eval.metrics``: the Wilson interval, pure numpy);
   - ``acevis.viewer`` is imported only by ``acevis.commands`` and ``acevis.bench``;
     ``acevis.bench`` only by ``acevis.commands``;
   - nothing imports ``acevis.commands`` except ``acevis.cli`` (and commands itself), and nothing
     imports ``acevis.cli``.
4. Every top-level module and subpackage of acevis has a place in the table (a new one is placed
   on purpose, not by default).
"""

from __future__ import annotations

import ast
import collections
import functools
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import pytest

PACKAGE_DIR = Path(__file__).resolve().parent.parent / "acevis"

BASE = frozenset({"acevis.config"})
CORE = BASE | {"acevis.core"}
EVERYTHING_BELOW_APPS = CORE | {
    "acevis.provenance", "acevis.presets", "acevis.sim", "acevis.record", "acevis.bag", "acevis.sources",
    "acevis.executors", "acevis.eval", "acevis.train",
}

MAY_IMPORT: dict[str, frozenset[str]] = {
    "acevis": frozenset(),
    "acevis.config": frozenset(),
    "acevis.core": CORE,
    "acevis.provenance": CORE,
    "acevis.presets": CORE,
    "acevis.executors": BASE,
    "acevis.sim": CORE,
    "acevis.record": CORE | {"acevis.provenance"},
    "acevis.bag": CORE | {"acevis.record", "acevis.provenance"},
    "acevis.sources": CORE | {"acevis.sim", "acevis.record", "acevis.bag"},
    "acevis.eval": CORE | {"acevis.provenance", "acevis.presets", "acevis.sim", "acevis.record", "acevis.bag",
                           "acevis.sources", "acevis.executors"},
    "acevis.train": CORE | {"acevis.provenance", "acevis.presets", "acevis.sim", "acevis.record", "acevis.bag",
                            "acevis.sources", "acevis.executors"},
    "acevis.viewer": EVERYTHING_BELOW_APPS,
    "acevis.bench": EVERYTHING_BELOW_APPS | {"acevis.viewer"},
    "acevis.commands": EVERYTHING_BELOW_APPS | {"acevis.viewer", "acevis.bench"},
    "acevis.cli": EVERYTHING_BELOW_APPS | {"acevis.viewer", "acevis.bench", "acevis.commands"},
}
"""Layer -> the other layers it may import (a layer is ``acevis.X``: a top-level module or subpackage)."""

ALLOWED_MODULES: dict[str, frozenset[str]] = {
    "acevis.train": frozenset({"acevis.eval.metrics"}),
}
"""Single modules of an otherwise forbidden layer that a layer may import, with the reason in the
module docstring (train's reports quote eval's Wilson intervals)."""


@dataclass(frozen=True)
class Edge:
    src: str
    dst: str
    kind: str  # module | function | lazy | typing
    path: str
    line: int

    def where(self) -> str:
        return f"{self.path}:{self.line}"


def module_names(package_dir: Path) -> dict[str, tuple[Path, bool]]:
    """``{dotted name: (file, is_package)}`` of every module under ``package_dir``."""
    root = package_dir.parent
    mods: dict[str, tuple[Path, bool]] = {}
    for p in sorted(package_dir.rglob("*.py")):
        parts = list(p.relative_to(root).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        mods[".".join(parts)] = (p, is_pkg)
    return mods


def _targets(mod: str, is_pkg: bool, node: ast.Import | ast.ImportFrom, mods: dict[str, tuple[Path, bool]]) -> list[str]:
    """The package modules an import statement loads (``from pkg import sub`` counts ``pkg.sub``)."""
    names: list[str] = []
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        if node.level:
            base = mod.split(".") if is_pkg else mod.split(".")[:-1]
            base = base[: len(base) - (node.level - 1)]
            target = ".".join(base + ([node.module] if node.module else []))
        else:
            target = node.module or ""
        for a in node.names:
            sub = f"{target}.{a.name}"
            names.append(sub if sub in mods else target)
    out = []
    for name in names:
        while name not in mods and "." in name:
            name = name.rsplit(".", 1)[0]
        if name in mods:
            out.append(name)
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def import_edges(package_dir: Path) -> list[Edge]:
    """Every import of every module under ``package_dir``, with where it runs (see the module docstring)."""
    mods = module_names(package_dir)
    root = package_dir.parent
    edges: list[Edge] = []
    for mod, (path, is_pkg) in mods.items():
        rel = path.relative_to(root).as_posix()
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))

        def visit(node: ast.AST, kind: str, mod: str = mod, is_pkg: bool = is_pkg, rel: str = rel) -> None:
            if isinstance(node, ast.Import | ast.ImportFrom):
                for t in _targets(mod, is_pkg, node, mods):
                    edges.append(Edge(mod, t, kind, rel, node.lineno))
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and kind != "typing":
                if node.value in mods and node.value not in (mod, "acevis"):
                    edges.append(Edge(mod, node.value, "lazy", rel, node.lineno))
            if isinstance(node, ast.If) and _is_type_checking(node.test):
                for child in node.body:
                    visit(child, "typing")
                for child in node.orelse:
                    visit(child, kind)
                return
            inner = "function" if kind == "module" and isinstance(
                node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda) else kind
            for child in ast.iter_child_nodes(node):
                visit(child, inner)

        visit(tree, "module")
    return edges


def layer_of(module: str) -> str:
    """``acevis.X`` of ``acevis.X.Y...`` (``acevis`` itself for the package's ``__init__``)."""
    return ".".join(module.split(".")[:2])


def find_cycles(edges: Iterable[Edge]) -> list[list[str]]:
    """The import cycles of ``edges``: one shortest cycle (``[a, b, ..., a]``) per strongly connected
    component of more than one module (or a module importing itself)."""
    graph: dict[str, set[str]] = collections.defaultdict(set)
    for e in edges:
        graph[e.src].add(e.dst)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    comps: list[set[str]] = []

    def strongconnect(v: str) -> None:  # Tarjan, iterative enough for a package of a few hundred modules
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph[v]:
                comps.append(comp)

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    cycles = []
    for comp in comps:
        start = min(comp)
        prev: dict[str, str] = {}
        queue = collections.deque([start])
        found = None
        while queue and found is None:  # breadth first inside the component: the shortest way back
            v = queue.popleft()
            for w in sorted(graph[v] & comp):
                if w == start:
                    found = v
                    break
                if w not in prev:
                    prev[w] = v
                    queue.append(w)
        path = [start]
        v = found if found is not None else start
        back = []
        while v != start:
            back.append(v)
            v = prev[v]
        path += list(reversed(back)) + [start]
        cycles.append(path)
    return sorted(cycles)


def describe_cycle(cycle: list[str], edges: Iterable[Edge]) -> str:
    """``a -> b (acevis/a.py:12) -> a (acevis/b.py:3)``: each step with its first import line."""
    first: dict[tuple[str, str], Edge] = {}
    for e in edges:
        first.setdefault((e.src, e.dst), e)
    steps = [cycle[0]] + [f"{b} ({first[(a, b)].where()}, {first[(a, b)].kind})" for a, b in zip(cycle, cycle[1:], strict=False)]
    return " -> ".join(steps)


def layer_violations(edges: Iterable[Edge]) -> list[str]:
    """One line per import that crosses the layers the wrong way (see :data:`MAY_IMPORT`)."""
    bad = []
    for e in edges:
        src, dst = layer_of(e.src), layer_of(e.dst)
        if src == dst or dst == "acevis":
            continue
        allowed = MAY_IMPORT.get(src)
        if allowed is None or dst in allowed or e.dst in ALLOWED_MODULES.get(src, frozenset()):
            continue
        may = f"may import only {', '.join(sorted(allowed))}" if allowed else "imports nothing from acevis"
        bad.append(f"{e.where()}: {e.src} imports {e.dst} ({e.kind}); {src} {may}")
    return sorted(set(bad))


@functools.cache
def _package_edges() -> tuple[Edge, ...]:
    return tuple(import_edges(PACKAGE_DIR))


def test_the_graph_sees_every_kind_of_import():
    edges = _package_edges()
    kinds = collections.Counter(e.kind for e in edges)
    assert kinds["module"] > 300 and kinds["function"] > 300, kinds
    have = {(e.src, e.dst, e.kind) for e in edges}
    assert ("acevis.eval", "acevis.eval.runner", "module") in have  # from acevis.eval.runner import ...
    assert ("acevis.cli", "acevis.commands.run", "lazy") in have  # the subcommand table names its modules
    assert any(e.kind == "typing" for e in edges)


def test_module_level_imports_form_no_cycle():
    edges = [e for e in _package_edges() if e.kind == "module"]
    cycles = find_cycles(edges)
    assert not cycles, "import cycles at module level:\n" + "\n".join(describe_cycle(c, edges) for c in cycles)


def test_module_and_function_level_imports_form_no_cycle():
    edges = [e for e in _package_edges() if e.kind in ("module", "function")]
    cycles = find_cycles(edges)
    assert not cycles, "import circles (module + function level):\n" + "\n".join(
        describe_cycle(c, edges) for c in cycles)


def test_no_circle_even_through_type_checking_imports():
    edges = [e for e in _package_edges() if e.kind in ("module", "function", "typing")]
    cycles = find_cycles(edges)
    assert not cycles, "import circles (module + function + TYPE_CHECKING):\n" + "\n".join(
        describe_cycle(c, edges) for c in cycles)


def test_layers_import_only_downwards():
    bad = layer_violations(_package_edges())
    assert not bad, "imports against the layers of DESIGN.md:\n" + "\n".join(bad)


def test_only_the_cli_imports_the_commands():
    bad = [f"{e.where()}: {e.src} imports {e.dst} ({e.kind})" for e in _package_edges()
           if layer_of(e.dst) == "acevis.commands" and layer_of(e.src) not in ("acevis.commands", "acevis.cli")]
    bad += [f"{e.where()}: {e.src} imports {e.dst} ({e.kind})" for e in _package_edges()
            if e.dst == "acevis.cli" and e.src != "acevis.cli"]
    assert not bad, "only acevis.cli may import acevis.commands, and nothing imports acevis.cli:\n" + "\n".join(bad)


def test_the_base_imports_nothing_from_acevis():
    bad = [f"{e.where()}: {e.src} imports {e.dst} ({e.kind})" for e in _package_edges()
           if layer_of(e.src) in BASE and layer_of(e.dst) != layer_of(e.src) and e.dst != "acevis"]
    assert not bad, "the dependency-free base (ConfigError, check_range) imports acevis:\n" + "\n".join(bad)


def test_every_layer_has_a_place():
    layers = {layer_of(m) for m in module_names(PACKAGE_DIR)}
    assert layers - set(MAY_IMPORT) == set(), "place these in MAY_IMPORT (tests/test_layers.py)"


# --- the checker itself, on a made-up package ----------------------------------------------


def _write(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        p = root / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return root / "acevis"


def test_checker_names_a_module_level_cycle_and_tells_kinds_apart(tmp_path):
    pkg = _write(tmp_path, {
        "acevis/__init__.py": "",
        "acevis/core/__init__.py": "",
        "acevis/core/a.py": "from acevis.core import b\n",
        "acevis/core/b.py": "from . import c\n",
        "acevis/core/c.py": "import acevis.core.a\n",
        "acevis/core/d.py": "def f():\n    from acevis.core import e\n",
        "acevis/core/e.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from acevis.core.d import f\n",
    })
    edges = import_edges(pkg)
    cycles = find_cycles([e for e in edges if e.kind == "module"])
    assert cycles == [["acevis.core.a", "acevis.core.b", "acevis.core.c", "acevis.core.a"]]
    text = describe_cycle(cycles[0], edges)
    assert "acevis/core/c.py:1" in text and text.startswith("acevis.core.a -> acevis.core.b")
    kinds = {(e.src, e.dst): e.kind for e in edges}
    assert kinds[("acevis.core.d", "acevis.core.e")] == "function"
    assert kinds[("acevis.core.e", "acevis.core.d")] == "typing"
    assert find_cycles([e for e in edges if e.kind in ("module", "function")]) == cycles


@pytest.mark.parametrize(("src", "line", "ok"), [
    ("acevis/core/x.py", "from acevis.sim import world\n", False),
    ("acevis/core/x.py", "def f():\n    import acevis.viewer.app\n", False),
    ("acevis/core/x.py", "from acevis.config import ConfigError\n", True),
    ("acevis/config.py", "def f():\n    from acevis.core.geometry import Bbox\n", False),
    ("acevis/eval/x.py", "from acevis.commands import run\n", False),
    ("acevis/train/x.py", "from acevis.eval.runner import evaluate\n", False),
    ("acevis/train/x.py", "from acevis.eval.metrics import wilson\n", True),
    ("acevis/train/x.py", "from acevis.executors import make_executor\n", True),
    ("acevis/cli.py", "from acevis.commands import run\n", True),
])
def test_checker_names_the_offending_import(tmp_path, src, line, ok):
    files = {f"acevis/{p}/__init__.py": "" for p in ("core", "sim", "viewer", "eval", "train", "commands")}
    files.update({"acevis/__init__.py": "", "acevis/config.py": "", "acevis/executors.py": "",
                  "acevis/sim/world.py": "", "acevis/viewer/app.py": "", "acevis/core/geometry.py": "",
                  "acevis/commands/run.py": "", "acevis/eval/runner.py": "", "acevis/eval/metrics.py": "",
                  "acevis/cli.py": "", src: line})
    bad = layer_violations(import_edges(_write(tmp_path, files)))
    if ok:
        assert bad == []
    else:
        assert len(bad) == 1 and bad[0].startswith(f"{src}:") and " imports acevis." in bad[0], bad
