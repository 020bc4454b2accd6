"""The layout keeps its layers: read from the import graph of every module, not from a list.

The product is layered (``docs/ARCHITECTURE.md``): ``protocols`` (the wire contract) at the
bottom, ``kinematics`` (the nominal body) on it, ``robot_sim`` and ``components`` (the
processes) above, ``deploy`` and ``experiments`` (what starts and drives them) on top;
``examples`` (controllers a user copies) use the public controller API only, and nothing of
the product imports them; ``support``, ``benchmarks`` and ``tests`` are outside the product
and may use all of it. Each
``components.<name>`` counts as a package of its own, so that the controller shell, the
controllers and the recorder cannot quietly come to depend on one another in a circle.

Every import statement counts, wherever it is in the file (a lazy import inside a function
is a dependency all the same); the module-level cycle check leaves out imports under ``if
TYPE_CHECKING:``, which never run, because a pair of modules that name each other's types in
annotations (``protocols.bus`` and ``protocols.lockstep``, ``deploy.deployment`` and
``deploy.security``) is no import cycle.
"""

from __future__ import annotations

import ast
import functools
import graphlib
import itertools
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PRODUCT = ("protocols", "kinematics", "robot_sim", "components", "deploy", "experiments")
OUTSIDE_THE_PRODUCT = ("support", "benchmarks", "tests")
#: Installed beside the product (``aicub control examples.<name>:CLASS``), used by nothing in it.
EXAMPLES = ("examples",)
TOP_LEVEL = PRODUCT + EXAMPLES + OUTSIDE_THE_PRODUCT


@dataclass(frozen=True)
class Import:
    """One import statement by which a project module imports another."""

    importer: str  # dotted module name, e.g. "components.arm.node"
    imported: str  # the project module the statement loads, e.g. "components.ik.controller"
    statement: str  # the statement (unparsed), e.g. "from components.ik import controller"
    where: str  # "components/arm/node.py:12"
    runs: bool  # False under `if TYPE_CHECKING:`

    def __str__(self) -> str:
        return f"{self.where}: {self.importer} imports {self.imported} ({self.statement!r})"


def package_of(module: str) -> str:
    """The package a module belongs to for the layering rules: its top-level package, except
    under ``components`` where each ``components.<name>`` (package or module) is one."""
    parts = module.split(".")
    if parts[0] == "components" and len(parts) > 1:
        return ".".join(parts[:2])
    return parts[0]


def top_level_of(module: str) -> str:
    return module.split(".")[0]


def project_modules() -> dict[str, Path]:
    """Every module of the project by dotted name (a package by its ``__init__.py``)."""
    modules = {}
    for top in TOP_LEVEL:
        for path in (ROOT / top).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    return modules


def type_checking_only(tree: ast.Module) -> set[ast.stmt]:
    """The statements that only a type checker runs: the bodies of ``if TYPE_CHECKING:``."""
    statements: set[ast.stmt] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and ast.unparse(node.test) in (
            "TYPE_CHECKING",
            "typing.TYPE_CHECKING",
        ):
            for inner in node.body:
                statements.update(n for n in ast.walk(inner) if isinstance(n, ast.stmt))
    return statements


def named_targets(node: ast.Import | ast.ImportFrom, module: str, is_package: bool) -> list[str]:
    """The dotted names an import statement asks for: for ``from a.b import c``, ``a.b.c``,
    which is module ``a.b.c`` if there is one and a name in ``a.b`` otherwise."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if node.level:  # relative: counted from the importing module's package
        package = module.split(".") if is_package else module.split(".")[:-1]
        base = ".".join(package[: len(package) - node.level + 1])
        source = f"{base}.{node.module}" if node.module else base
    else:
        source = node.module or ""
    return [f"{source}.{alias.name}" for alias in node.names]


def resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The project module a dotted name loads: the longest prefix of it that is a module."""
    parts = name.split(".")
    while parts:
        if ".".join(parts) in modules:
            return ".".join(parts)
        parts.pop()
    return None


@functools.cache
def project_imports() -> tuple[Import, ...]:
    modules = project_modules()
    found = []
    for module, path in sorted(modules.items()):
        tree = ast.parse(path.read_text(), filename=str(path))
        for_type_checker = type_checking_only(tree)
        is_package = path.name == "__init__.py"
        for node in ast.walk(tree):
            if not isinstance(node, ast.Import | ast.ImportFrom):
                continue
            for name in named_targets(node, module, is_package):
                if top_level_of(name) not in TOP_LEVEL:
                    continue  # the standard library or a dependency
                imported = resolve(name, modules)
                assert imported is not None, f"{path}:{node.lineno}: cannot resolve {name}"
                if imported != module:
                    found.append(
                        Import(
                            importer=module,
                            imported=imported,
                            statement=ast.unparse(node),
                            where=f"{path.relative_to(ROOT)}:{node.lineno}",
                            runs=node not in for_type_checker,
                        )
                    )
    return tuple(found)


def test_the_graph_is_read_from_every_package():
    """A guard for the rules below: a wrong root or parser would let them all pass on nothing."""
    importers = {top_level_of(i.importer) for i in project_imports()}
    assert importers == set(TOP_LEVEL)
    assert any(
        i.importer == "components.arm.node" and i.imported.startswith("components.control")
        for i in project_imports()
    )


@dataclass(frozen=True)
class Rule:
    """The modules under the top-level packages ``importers`` import none under ``forbidden``."""

    importers: tuple[str, ...]
    forbidden: tuple[str, ...]
    why: str


def everything_but(*allowed: str) -> tuple[str, ...]:
    return tuple(top for top in TOP_LEVEL if top not in allowed)


RULES = (
    Rule(
        ("protocols",),
        everything_but("protocols"),
        "the wire contract is the bottom layer: every process and tool imports it",
    ),
    Rule(
        ("kinematics",),
        everything_but("kinematics", "protocols"),
        "the nominal body is pure maths that the simulator and the controllers share",
    ),
    Rule(
        ("components",),
        ("robot_sim", "deploy", "experiments", *EXAMPLES, *OUTSIDE_THE_PRODUCT),
        "a component reaches the robot over the bus only (so it runs on a real iCub too) and is "
        "started by deploy, never the other way round",
    ),
    Rule(
        ("robot_sim",),
        ("components", "deploy", "experiments", *EXAMPLES, *OUTSIDE_THE_PRODUCT),
        "the robot server is the robot: it knows the wire contract and the body, not who drives it",
    ),
    Rule(
        ("deploy", "experiments"),
        EXAMPLES + OUTSIDE_THE_PRODUCT,
        "the product is installed without tests, benchmarks and their support, and runs an "
        "example only as a user's controller, by its MODULE:CLASS",
    ),
    Rule(
        EXAMPLES,
        ("robot_sim", "deploy", "experiments", *OUTSIDE_THE_PRODUCT),
        "an example is a user's controller: the controller API, the body and the wire contract",
    ),
    Rule(
        ("support", "benchmarks"),
        ("tests",),
        "tests and benchmarks share support, not each other's modules",
    ),
    Rule(("support",), ("benchmarks",), "benchmarks use support, not the other way round"),
)


@pytest.mark.parametrize("rule", RULES, ids=lambda rule: "+".join(rule.importers))
def test_a_layer_imports_nothing_of_the_layers_it_must_not_know(rule: Rule):
    offending = [
        str(i)
        for i in project_imports()
        if top_level_of(i.importer) in rule.importers and top_level_of(i.imported) in rule.forbidden
    ]
    importers, forbidden = " and ".join(rule.importers), ", ".join(rule.forbidden)
    assert not offending, f"{importers} must not import {forbidden} ({rule.why}):\n" + "\n".join(
        offending
    )


def first_cycle(edges: Iterable[tuple[str, str]]) -> list[str] | None:
    """One cycle of the graph as ``[a, b, …, a]``, each node importing the next; None if it
    has none."""
    imported_by: dict[str, set[str]] = {}
    for importer, imported in edges:
        imported_by.setdefault(importer, set()).add(imported)
    try:
        graphlib.TopologicalSorter(imported_by).prepare()
    except graphlib.CycleError as error:
        # graphlib lists a cycle with each node a predecessor (here: imported by) of the next
        return list(reversed(error.args[1]))
    return None


def cycle_report(
    cycle: list[str], imports: Iterable[Import], node_of: Callable[[str], str]
) -> Iterator[str]:
    """Each step of the cycle with one import statement that makes it; ``node_of`` maps a
    module to the cycle's nodes (its package, or itself)."""
    imports = list(imports)
    for importer, imported in itertools.pairwise(cycle):
        step = next(
            i
            for i in imports
            if node_of(i.importer) == importer and node_of(i.imported) == imported
        )
        yield f"{importer} -> {imported}: {step}"


def test_no_import_cycle_between_packages():
    between = [i for i in project_imports() if package_of(i.importer) != package_of(i.imported)]
    cycle = first_cycle((package_of(i.importer), package_of(i.imported)) for i in between)
    assert cycle is None, "packages import each other in a circle:\n" + "\n".join(
        cycle_report(cycle, between, package_of)
    )


def test_no_import_cycle_between_modules():
    running = [i for i in project_imports() if i.runs]
    cycle = first_cycle((i.importer, i.imported) for i in running)
    assert cycle is None, "modules import each other in a circle:\n" + "\n".join(
        cycle_report(cycle, running, lambda module: module)
    )
