"""The layers of ../shared/DESIGN.md, kept true by walking every import with ``ast``.

Three rules, each over every module of ``camera_models`` and ``epec_ground``:

1. **No upward import.** Ranks, lowest first (an import may go to its own rank or below):
   ``epec_ground.base`` (``errors``, ``fileio``, ``yamlio``, ``plain``, ``transforms``,
   ``units``, ``identity``) → ``config`` (the base layer's configuration, under the name SPEC
   §2 gives it) → ``camera_models`` → ``fiducial``, ``arm`` → ``epec`` (with ``checks``) →
   ``downlink``, ``uplink``, ``report``, ``history``, ``calibration``, ``uncertainty`` →
   ``pipeline``, ``review``, ``trend`` → ``sim`` (the synthetic rover, which may use
   everything below it) → ``cli``, ``demo``. ``camera_models`` imports nothing from
   ``epec_ground`` at all (it is a library of its own). Function-level imports count (a lazy
   import is still a dependency); imports under ``if TYPE_CHECKING:`` do not (they never run
   and name types for annotations only).
2. **No import circle** between modules: the graph of every import that runs, module-level
   *and* function-level (a lazy import that closes a loop only hides it), has no strongly
   connected component of more than one module. Package ``__init__`` files count as modules
   only when imported by name (``from epec_ground.arm import load_arm``), not as the implicit
   parent of every submodule import (Python runs them first, so they cannot close a loop).
3. **No private name across packages**: ``from a.b import _x``, ``import a._b`` or
   ``module._x`` (an attribute of an imported module) where the importer lives in another
   package than ``a.b`` (a package = the folder holding the module).

What is still in the way is in ``ALLOWED``, each with its reason: the test fails on any new
violation *and* on an allowance that no longer matches anything, so the list only shrinks.
It also keeps every function of ``pipeline``, ``review`` and ``cli`` within 60 lines, and
every signature outside ``cli`` within 12 parameters (grouped inputs are small records).
Run ``python tests/test_layers.py`` to print the whole report.
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOTS = ("camera_models", "epec_ground")

#: Ranks of ../shared/DESIGN.md, lowest first; a module takes the rank of its longest prefix.
RANKS: tuple[tuple[str, ...], ...] = (
    ("epec_ground", "epec_ground.base"),
    ("epec_ground.config",),
    ("camera_models",),
    ("epec_ground.fiducial", "epec_ground.arm"),
    ("epec_ground.epec", "epec_ground.checks"),
    ("epec_ground.downlink", "epec_ground.uplink", "epec_ground.report",
     "epec_ground.history", "epec_ground.calibration", "epec_ground.uncertainty"),
    ("epec_ground.pipeline", "epec_ground.review", "epec_ground.trend", "epec_ground.mission"),
    ("epec_ground.sim",),
    ("epec_ground.cli", "epec_ground.demo"),
)

#: Violations still in place, each ``(rule, importer, imported)`` with the reason it stays
#: (none left since review's calibration checks moved to ``review/calibration.py``, issue 24).
ALLOWED: dict[tuple[str, str, str], str] = {}


@dataclass(frozen=True)
class Import:
    """One imported module (or private name) as written in one module."""

    importer: str
    target: str           # the module imported (a submodule when ``from pkg import mod``)
    name: str | None      # the name taken from it (``from target import name``), if any
    line: int
    function_level: bool
    type_checking: bool


def module_files() -> dict[str, Path]:
    """Every module of the two packages by dotted name (``pkg/__init__.py`` is ``pkg``)."""
    files: dict[str, Path] = {}
    for root in ROOTS:
        for path in sorted((REPO / root).rglob("*.py")):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            files[".".join(parts)] = path
    return files


def is_package(module: str, files: dict[str, Path]) -> bool:
    return files[module].name == "__init__.py"


def package_of(module: str, files: dict[str, Path]) -> str:
    """The folder a module lives in, as a dotted name (a package is its own folder)."""
    return module if is_package(module, files) else module.rpartition(".")[0]


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _resolve_from(importer: str, node: ast.ImportFrom, files: dict[str, Path]) -> str:
    if not node.level:
        return node.module or ""
    base = package_of(importer, files).split(".")
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(module: str, files: dict[str, Path]) -> list[Import]:
    """Every import of ``module`` that names a module of the two packages."""
    tree = ast.parse(files[module].read_text(encoding="utf-8"), str(files[module]))
    found: list[Import] = []
    # names bound to an imported module, for ``module._x`` attribute access
    aliases: dict[str, tuple[str, bool, bool]] = {}

    def visit(node: ast.AST, in_function: bool, in_type_checking: bool) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.body:
                visit(child, in_function, True)
            for child in node.orelse:
                visit(child, in_function, in_type_checking)
            return
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in ROOTS and alias.name in files:
                    found.append(Import(module, alias.name, None, node.lineno, in_function,
                                        in_type_checking))
                    if alias.asname:
                        aliases[alias.asname] = (alias.name, in_function, in_type_checking)
        elif isinstance(node, ast.ImportFrom):
            source = _resolve_from(module, node, files)
            if source.split(".")[0] in ROOTS:
                for alias in node.names:
                    sub = f"{source}.{alias.name}"
                    if sub in files:       # from pkg import submodule
                        found.append(Import(module, sub, None, node.lineno, in_function,
                                            in_type_checking))
                        aliases[alias.asname or alias.name] = (sub, in_function,
                                                               in_type_checking)
                    elif source in files:
                        found.append(Import(module, source, alias.name, node.lineno,
                                            in_function, in_type_checking))
        elif (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
              and node.value.id in aliases and node.attr.startswith("_")
              and not node.attr.startswith("__")):
            target, function_level, type_checking = aliases[node.value.id]
            found.append(Import(module, target, node.attr, node.lineno, function_level,
                                type_checking))
        nested = in_function or isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef
                                                | ast.Lambda)
        for child in ast.iter_child_nodes(node):
            visit(child, nested, in_type_checking)

    visit(tree, False, False)
    return found


def rank_of(module: str) -> int:
    best, best_len = -1, -1
    for rank, prefixes in enumerate(RANKS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best_len:
                best, best_len = rank, len(prefix)
    return best


def _private(text: str) -> bool:
    return text.startswith("_") and not text.startswith("__")


def violations() -> list[tuple[tuple[str, str, str], str]]:
    """Every broken rule as ``((rule, importer, imported), where)``, sorted."""
    files = module_files()
    edges: dict[str, set[str]] = {m: set() for m in files}
    where: dict[tuple[str, str], str] = {}
    found: set[tuple[tuple[str, str, str], str]] = set()
    for module in files:
        for imp in imports_of(module, files):
            at = f"{files[module].relative_to(REPO)}:{imp.line}"
            if imp.type_checking:
                continue
            if imp.target != imp.importer:
                edges[module].add(imp.target)
                where.setdefault((module, imp.target), at)
            if module.startswith("camera_models") and imp.target.startswith("epec_ground"):
                found.add((("upward", module, imp.target), at))
            elif rank_of(imp.target) > rank_of(module):
                found.add((("upward", module, imp.target), at))
            crosses = package_of(module, files) != package_of(imp.target, files)
            private_module = any(_private(p) for p in imp.target.split("."))
            if crosses and (private_module or (imp.name and _private(imp.name))):
                shown = f"{imp.target}.{imp.name}" if imp.name else imp.target
                found.add((("private", module, shown), at))
    for component in strongly_connected(edges):
        if len(component) > 1:
            members = sorted(component)
            loop = ", ".join(members)
            at = "; ".join(where[(a, b)] for a in members for b in sorted(edges[a])
                           if b in component)
            found.add((("circle", members[0], loop), at))
    return sorted(found)


def strongly_connected(edges: dict[str, set[str]]) -> list[set[str]]:
    """Tarjan's components of a directed graph (iterative: no recursion limit)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []
    counter = 0
    for start in sorted(edges):
        if start in index:
            continue
        work = [(start, iter(sorted(edges[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            advanced = False
            for child in children:
                if child not in edges:
                    continue
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(edges[child]))))
                    advanced = True
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            if advanced:
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                components.append(component)
    return components


#: The orchestration packages, and the most lines a function there may take (DESIGN.md:
#: a step that does not fit is a named step of its own).
ORCHESTRATION = ("epec_ground.pipeline", "epec_ground.review", "epec_ground.cli")
MAX_FUNCTION_LINES = 60


def long_functions(max_lines: int = MAX_FUNCTION_LINES) -> list[tuple[int, str]]:
    """``(lines, "module:line name")`` of each function in :data:`ORCHESTRATION` longer
    than ``max_lines`` (from its ``def`` to its last line, docstring included), longest
    first."""
    found = []
    for module, path in module_files().items():
        if not module.startswith(ORCHESTRATION):
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > max_lines:
                    found.append((lines, f"{module}:{node.lineno} {node.name}"))
    return sorted(found, reverse=True)


#: The most parameters a signature outside ``cli`` may take (issue 24 item 6: inputs that
#: travel together are a small record named for what it holds, not a long list).
MAX_PARAMETERS = 12


def wide_signatures(max_parameters: int = MAX_PARAMETERS) -> list[tuple[int, str]]:
    """``(parameters, "module:line name")`` of each function outside ``cli`` with more
    than ``max_parameters`` positional and keyword parameters (``self``/``cls`` of a
    method, ``*args`` and ``**kwargs`` not counted), widest first."""
    found = []
    for module, path in module_files().items():
        if module.startswith("epec_ground.cli"):
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = node.args
                names = [p.arg for p in a.posonlyargs + a.args + a.kwonlyargs]
                if names[:1] in (["self"], ["cls"]):
                    names = names[1:]
                if len(names) > max_parameters:
                    found.append((len(names), f"{module}:{node.lineno} {node.name}"))
    return sorted(found, reverse=True)


def report() -> str:
    lines = []
    for key, at in violations():
        mark = "allowed" if key in ALLOWED else "VIOLATION"
        lines.append(f"{mark:9s} {key[0]:7s} {key[1]} -> {key[2]}  ({at})")
    lines += [f"too long  {n} lines  {where}" for n, where in long_functions()]
    lines += [f"too wide  {n} parameters  {where}" for n, where in wide_signatures()]
    longest = long_functions(0)[:1]
    if longest:
        lines.append(f"longest orchestration function: {longest[0][1]} ({longest[0][0]} "
                     "lines)")
    widest = wide_signatures(0)[:1]
    if widest:
        lines.append(f"widest signature outside cli: {widest[0][1]} ({widest[0][0]} "
                     "parameters)")
    return "\n".join(lines) or "no violation"


# ------------------------------------------------------------------------------- the tests


def test_every_module_has_a_rank():
    unranked = [m for m in module_files() if rank_of(m) < 0 and not m.startswith("camera")]
    assert not unranked, f"modules outside every layer of DESIGN.md: {unranked}"


def test_no_upward_import_circle_or_private_name_across_packages():
    found = violations()
    new = [f"{k[0]}: {k[1]} -> {k[2]} ({at})" for k, at in found if k not in ALLOWED]
    assert not new, "import rules of DESIGN.md broken:\n" + "\n".join(new)


def test_every_allowance_still_needed():
    keys = {k for k, _ in violations()}
    stale = [k for k in ALLOWED if k not in keys]
    assert not stale, f"fixed: remove from ALLOWED in tests/test_layers.py: {stale}"


def test_no_orchestration_function_over_60_lines():
    """pipeline/, review/ and cli/ read as named steps (issue 24 item 8)."""
    assert not long_functions(), f"over {MAX_FUNCTION_LINES} lines: {long_functions()}"
    assert long_functions(0), "the walker found no function at all"


def test_no_signature_over_12_parameters_outside_cli(tmp_path, monkeypatch):
    """Long positional lists become small records (issue 24 item 6); the counter counts
    positional and keyword parameters, not ``self``, and skips ``cli/`` (click options)."""
    assert not wide_signatures(), f"over {MAX_PARAMETERS} parameters: {wide_signatures()}"
    assert wide_signatures(0), "the walker found no function at all"
    pkg = tmp_path / "epec_ground"
    (pkg / "cli").mkdir(parents=True)
    (tmp_path / "camera_models").mkdir()
    many = ", ".join(f"p{i}" for i in range(12))
    (pkg / "wide.py").write_text(f"def f({many}, *, extra=1):\n    pass\n"
                                 f"class C:\n    def m(self, {many}):\n        pass\n")
    (pkg / "cli" / "main.py").write_text(f"def main({many}, *, extra=1):\n    pass\n")
    monkeypatch.setattr(sys.modules[__name__], "REPO", tmp_path)
    assert wide_signatures() == [(13, "epec_ground.wide:1 f")]


def test_the_walker_sees_each_kind_of_violation(tmp_path, monkeypatch):
    """The rules fail where they should: a planted upward import, circle and private name."""
    pkg = tmp_path / "epec_ground"
    (pkg / "arm").mkdir(parents=True)
    (tmp_path / "camera_models").mkdir()
    (tmp_path / "camera_models" / "__init__.py").write_text("")
    (tmp_path / "camera_models" / "cahv.py").write_text(
        "def f():\n    from epec_ground.epec import g\n")
    (pkg / "__init__.py").write_text("")
    (pkg / "epec.py").write_text("from epec_ground.arm.dh import _as_joints\n")
    (pkg / "arm" / "__init__.py").write_text("")
    (pkg / "arm" / "dh.py").write_text("def f():\n    from epec_ground.arm import sag\n")
    (pkg / "arm" / "sag.py").write_text(
        "import epec_ground.arm.dh as dh\nX = dh._private\n")
    (pkg / "report.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
        "    from epec_ground.pipeline import Sol\n")
    (pkg / "pipeline.py").write_text("")
    monkeypatch.setattr(sys.modules[__name__], "REPO", tmp_path)
    keys = {k for k, _ in violations()}
    assert keys == {
        ("upward", "camera_models.cahv", "epec_ground.epec"),
        ("private", "epec_ground.epec", "epec_ground.arm.dh._as_joints"),
        ("circle", "epec_ground.arm.dh", "epec_ground.arm.dh, epec_ground.arm.sag"),
    }


if __name__ == "__main__":
    print(report())
