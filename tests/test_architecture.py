"""The package's shape, read from its source (AST): the floors of docs/architecture.md, no import cycles, no
library code importing a command module, imports at the top, small modules, no import-time environment writes.

Function-level imports count as edges: an import hidden in a function body still runs one module from another.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "pomp_jax"
ARCHITECTURE = PACKAGE.parent / "docs" / "architecture.md"
MAX_LINES = 600
MAX_FUNCTION_LEVEL_IMPORTS = 40          # of pomp_jax modules, in the whole package
OPTIONAL_EXTRAS = ("jax2onnx", "onnx", "onnxruntime", "imageio", "imageio_ffmpeg", "PIL", "matplotlib")

# docs/architecture.md, "Floors": a module imports only modules on its own floor or below. The first match of a
# module's dotted name (prefix, most specific first) gives its floor.
FLOORS: tuple[tuple[str, int], ...] = (
    ("pomp_jax.errors", 1), ("pomp_jax.checkpoint", 1), ("pomp_jax.provenance", 1), ("pomp_jax.nn", 1),
    ("pomp_jax.optim", 1),
    ("pomp_jax.training", 1), ("pomp_jax.distributed", 1), ("pomp_jax.chunks", 1), ("pomp_jax.motion", 1),
    ("pomp_jax.kinematic", 2), ("pomp_jax.phase", 2), ("pomp_jax.sim", 2), ("pomp_jax.controls", 2),
    ("pomp_jax.eval.metrics", 2), ("pomp_jax.eval.fmd_encoder", 2), ("pomp_jax.eval.fmd_train", 2),
    ("pomp_jax.eval.report", 2), ("pomp_jax.eval.config", 2),
    ("pomp_jax.loop", 3), ("pomp_jax.realtime", 3), ("pomp_jax.realtime_mpc", 3),
    ("pomp_jax.eval", 4), ("pomp_jax.bundle", 4), ("pomp_jax.outputs", 4), ("pomp_jax.render", 4),
    ("pomp_jax.export", 4), ("pomp_jax.demo", 4), ("pomp_jax.demo_cli", 4), ("pomp_jax.pipeline", 4),
    ("pomp_jax.model_card", 4), ("pomp_jax.pack_cli", 4), ("pomp_jax.cli", 4),
    ("pomp_jax", 4),
)


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def floor_of(name: str) -> int:
    for prefix, floor in FLOORS:
        if name == prefix or name.startswith(prefix + "."):
            return floor
    raise AssertionError(f"{name} has no floor: add it to FLOORS here and to docs/architecture.md")


def _targets(name: str, node: ast.Import | ast.ImportFrom, is_package: bool) -> list[str]:
    """The pomp_jax modules an import statement loads."""
    mods = modules()
    if isinstance(node, ast.Import):
        found = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:
            here = name.split(".") if is_package else name.split(".")[:-1]
            here = here[: len(here) - (node.level - 1)]
            base = ".".join(here + ([node.module] if node.module else []))
        found = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
    out = []
    for t in found:
        if t == "pomp_jax" or t.startswith("pomp_jax."):
            while t not in mods and "." in t:
                t = t.rsplit(".", 1)[0]
            out.append(t)
    return out


class Imports:
    def __init__(self) -> None:
        self.edges: dict[str, set[str]] = {m: set() for m in modules()}
        self.function_level: list[tuple[str, int, str]] = []      # (module, line, statement)
        self.commands: set[str] = set()
        self.env_writes: list[tuple[str, int]] = []
        for name, path in modules().items():
            tree = ast.parse(path.read_text(), filename=str(path))
            top = set()
            for stmt in tree.body:                     # module level, including if TYPE_CHECKING / try blocks
                if isinstance(stmt, (ast.If, ast.Try)):
                    top.update(id(n) for n in ast.walk(stmt))
                top.add(id(stmt))
            for node in ast.walk(tree):
                if isinstance(node, ast.FunctionDef) and node.name.startswith("cmd_") and node in tree.body:
                    self.commands.add(name)
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    targets = _targets(name, node, path.name == "__init__.py")
                    self.edges[name].update(t for t in targets if t != name)
                    if id(node) not in top:
                        mod = node.module if isinstance(node, ast.ImportFrom) else node.names[0].name
                        if targets:
                            self.function_level.append((name, node.lineno, ast.unparse(node)))
                        elif not (mod or "").split(".")[0] in OPTIONAL_EXTRAS and (mod or "") != "mujoco":
                            self.function_level.append((name, node.lineno, ast.unparse(node)))
            for stmt in tree.body:                     # import-time writes of os.environ
                if isinstance(stmt, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    continue
                for node in ast.walk(stmt):
                    if isinstance(node, ast.Call) and ast.unparse(node.func).startswith("os.environ"):
                        self.env_writes.append((name, node.lineno))
                    elif isinstance(node, (ast.Assign, ast.AugAssign)) and "os.environ" in ast.unparse(node):
                        self.env_writes.append((name, node.lineno))


@cache
def imports() -> Imports:
    return Imports()


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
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
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    assert cycles(imports().edges) == []


def test_the_cycle_finder_finds_cycles():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_runs_up_the_floors():
    up = [(m, t, floor_of(m), floor_of(t)) for m, ts in imports().edges.items() for t in ts
          if floor_of(t) > floor_of(m) and not t.startswith(m + ".")]      # a package may re-export its modules
    assert up == [], "imports from a higher floor (module, target, floors): " + repr(up)


def test_every_floor_prefix_names_real_modules_and_the_map_names_every_room():
    mods = modules()
    for prefix, _ in FLOORS:
        assert any(m == prefix or m.startswith(prefix + ".") for m in mods), f"no module {prefix}"
    text = ARCHITECTURE.read_text()
    for m in mods:
        if m.count(".") == 1 and not m.endswith("__main__"):            # top-level modules and packages
            short = m.split(".", 1)[1]
            assert f"{short}/" in text or f"{short}.py" in text, f"docs/architecture.md does not place {m}"


def test_nothing_imports_a_command_module():
    imp = imports()
    assert imp.commands, "no command module found: the AST scan is broken"
    bad = [(m, t) for m, ts in imp.edges.items() for t in ts if t in imp.commands and m != "pomp_jax.cli"]
    assert bad == [], f"library code importing command modules: {bad}"


def test_imports_sit_at_the_top():
    fl = imports().function_level
    pomp = [f for f in fl if "pomp_jax" in f[2]]
    assert len(pomp) <= MAX_FUNCTION_LEVEL_IMPORTS, f"{len(pomp)} function-level pomp_jax imports: {pomp}"
    other = [f for f in fl if "pomp_jax" not in f[2]]
    assert len(other) <= MAX_FUNCTION_LEVEL_IMPORTS, f"{len(other)} function-level imports: {other}"


def test_no_import_time_environment_writes():
    """The entry point sets XLA_FLAGS / MUJOCO_GL when it runs (``cli.main``); no module does on import."""
    assert imports().env_writes == []


@pytest.mark.parametrize("name", sorted(modules()))
def test_module_is_small(name):
    n = len(modules()[name].read_text().splitlines())
    assert n <= MAX_LINES, f"{name}: {n} lines (at most {MAX_LINES}: split it by job)"
