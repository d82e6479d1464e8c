"""The house rules, checked on balbot's import graph (README "Layout").

Every ``import`` statement of the package counts, at module level or inside a function (a
function-local import is still a dependency; it only hides it), except those under
``if TYPE_CHECKING:``, which exist for annotations alone.  The oracle is the source itself,
parsed with :mod:`ast`: no import circle between modules, no import from a floor to a
higher one, the numerics free of rendering and of the command line, the commands free of
the numerics, and nothing below the command line prints or exits.
"""

from __future__ import annotations

import ast
import functools
import pathlib

import pytest

PKG = pathlib.Path(__file__).resolve().parent.parent / "balbot_cli"

#: Floors from the ground up; a module may import its own floor and the floors below.
FLOORS = ["ground", "robot", "estimate", "design", "firmware", "sim", "analysis", "render",
          "api", "cli"]
GROUND = {"balbot_cli", "balbot_cli.errors", "balbot_cli.warnings", "balbot_cli.fileio",
          "balbot_cli.chunks"}
NUMERICS = ("robot", "estimate", "design", "firmware", "sim", "analysis")


def _module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def floor(module: str) -> str:
    if module in GROUND:
        return "ground"
    if module == "balbot_cli.__main__":
        return "cli"
    return module.split(".")[1]


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return skip


def imports(module: str) -> set[str]:
    """The package's modules ``module`` imports (a package's ``__init__`` counts as itself)."""
    path = MODULES[module]
    tree = ast.parse(path.read_text())
    skip = _type_checking_nodes(tree)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join([*base, *([node.module] if node.module else [])])
            else:
                target = node.module or ""
            names = [f"{target}.{a.name}" for a in node.names]
            hits = [n for n in names if n in MODULES]
            found |= set(hits) if hits else ({target} if target in MODULES else set())
            if hits and target in MODULES and len(hits) < len(names):
                found.add(target)
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name in MODULES}
    found.discard(module)
    return found


@functools.cache
def graph() -> dict[str, set[str]]:
    """``{module: the modules it imports}``, parsed on first use (not at collection: every
    xdist worker collects every file)."""
    return {m: imports(m) for m in MODULES}


def test_the_graph_sees_every_module():
    assert len(MODULES) > 40
    assert "balbot_cli.design.lqr" in graph()["balbot_cli.design.loop"]  # loop.py imports it
    assert all(floor(m) in FLOORS for m in MODULES), sorted(m for m in MODULES
                                                            if floor(m) not in FLOORS)


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def upward(graph: dict[str, set[str]]) -> list[str]:
    """Every import from a floor to a higher one."""
    rank = {f: i for i, f in enumerate(FLOORS)}
    return sorted(f"{m} ({floor(m)}) -> {t} ({floor(t)})" for m, ts in graph.items()
                  for t in ts if rank[floor(t)] > rank[floor(m)])


def test_no_import_circles():
    assert circles(graph()) == []


def test_no_import_from_a_floor_to_a_higher_one():
    assert upward(graph()) == []


def test_numerics_import_neither_render_nor_cli():
    bad = sorted(f"{m} -> {t}" for m, ts in graph().items() if floor(m) in NUMERICS
                 for t in ts if floor(t) in ("render", "api", "cli"))
    assert bad == []


#: Where the command line still reaches past the API into a numerics floor (issue 24 is open
#: on this point: each command should make one ``api`` call).  The list may only shrink: a
#: new edge fails, and so does a listed edge that is gone (then strike it here).
CLI_DEBT = {
    ("cli.app", "firmware.json_export"),
    ("cli.app", "robot.params"),
    ("cli.commands.compare", "analysis.compare"),
    ("cli.commands.design", "analysis.views"),
    ("cli.commands.design", "design.designfile"),
    ("cli.commands.design", "design.stages"),
    ("cli.commands.design", "design.sweep"),
    ("cli.commands.design", "estimate.stage"),
    ("cli.commands.export", "firmware.bundle"),
    ("cli.commands.export", "firmware.c_source"),
    ("cli.commands.export", "firmware.json_export"),
    ("cli.commands.export", "firmware.layout"),
    ("cli.commands.export", "firmware.vectors"),
    ("cli.commands.filter", "analysis.views"),
    ("cli.commands.filter", "estimate.stage"),
    ("cli.commands.model", "analysis.views"),
    ("cli.commands.model", "robot.model"),
    ("cli.commands.robust", "design.scenarios"),
    ("cli.commands.robust", "sim.robust"),
    ("cli.commands.simulate", "design.scenarios"),
    ("cli.commands.simulate", "sim.montecarlo"),
    ("cli.commands.simulate", "sim.simulate"),
    ("cli.commands.sweep", "design.sweep"),
    ("cli.commands.tune", "analysis.tune"),  # the page and the sweep it shows (--csv)
    ("cli.commands.verify", "design.scenarios"),
    ("cli.commands.verify", "sim.mjcf"),
    ("cli.commands.verify", "sim.verify"),
    ("cli.common", "design.stages"),
    ("cli.common", "design.sweep"),
    ("cli.common", "estimate.stage"),
    ("cli.common", "robot.paramfile"),
    ("cli.common", "robot.params"),
    ("cli.common", "robot.units"),
}


def test_commands_import_no_numerics_beyond_the_listed_debt():
    """A command parses options, makes one library call, renders and writes."""
    edges = {(m.removeprefix("balbot_cli."), t.removeprefix("balbot_cli."))
             for m, ts in graph().items() if floor(m) == "cli" for t in ts
             if floor(t) in NUMERICS}
    assert sorted(edges - CLI_DEBT) == [], "new imports of numerics in the command line"
    assert sorted(CLI_DEBT - edges) == [], "gone from the command line: strike from CLI_DEBT"


@pytest.mark.parametrize("module", sorted(m for m in MODULES if floor(m) != "cli"))
def test_nothing_below_the_cli_prints_or_exits(module):
    tree = ast.parse(MODULES[module].read_text())
    calls = [ast.unparse(n.func) for n in ast.walk(tree) if isinstance(n, ast.Call)]
    assert not [c for c in calls if c in ("print", "sys.exit", "exit", "typer.echo",
                                          "typer.Exit")], module


@pytest.mark.parametrize("module", sorted(MODULES))
def test_a_module_over_800_lines_says_why(module):
    """The issue's rule: no module over 800 lines without a stated reason (``*Size.*``)."""
    text = MODULES[module].read_text()
    if text.count("\n") > 800:
        doc = ast.get_docstring(ast.parse(text)) or ""
        assert "*Size.* Over 800 lines:" in doc, module


def test_the_rules_catch_a_violation():
    """The checks above are not vacuous: a planted upward import and a planted circle are
    seen by the same functions the tests run on the real graph."""
    plant, text = "balbot_cli.robot.plant", "balbot_cli.render.text"
    planted = {**graph(), plant: graph()[plant] | {text}}
    assert upward(planted) == [f"{plant} (robot) -> {text} (render)"]
    loop, lqr = "balbot_cli.design.loop", "balbot_cli.design.lqr"
    assert lqr in graph()[loop]
    planted = {**graph(), lqr: graph()[lqr] | {loop}}
    assert circles(planted) == [[loop, lqr]]
