"""The package's import structure, read from the source (``ast``; nothing is imported): no import circles, and no
module importing a higher layer of :data:`LAYERS`.

Both module-level and function-level imports count (a deferred ``from .x import y`` inside a function is still a
dependency): ``from .x import ...``, ``from . import x``, ``from balance.x import ...`` and ``import balance.x``.
``from . import make_env`` (a name, not a submodule) is an import of the package itself (``balance/__init__.py``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = "balance"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE

#: the layers, lowest first: a module may import its own layer and those below it, never one above
LAYERS = {
    "spec": ["balance.robot_spec", "balance.modes", "balance.task"],  # the robot, the modes, the task's layouts
    # every setting: defaults, types, checks, the CLI grammar, the error type; the front ends' main() wrapper
    "config": ["balance.config", "balance.config.*", "balance.cli"],
    "assets": ["balance.assets"],
    "scene": ["balance.scene", "balance.mjcf"],
    "kernels": ["balance.kernels", "balance.kernels.*"],
    "env": ["balance.env", "balance"],  # the package itself: make_env, BalanceEnv, EnvConfig
    "runs": ["balance.runs", "balance.outputs"],  # run directories, checkpoints, file IO, evaluation folders
    "train_config": ["balance.train_config"],  # a run's typed config, its saved dict, the rsl-rl dicts, resume
    "learning": ["balance.logger", "balance.runner", "balance.fast_ppo", "balance.batched", "balance.distributed"],
    "training": ["balance.training"],  # train.py's run assembly
    "top": [
        "balance.player",
        "balance.evaluation",
        "balance.deploy",
        "balance.export",
        "balance.recording",
        "balance.sim2sim",
        "balance.sweep",
        "balance.sweep.*",
        "balance.bench",
        "balance.precompile",
        "balance.curves",
        "balance.physics_study",
    ],
}


def module_files(root: Path = ROOT, package: str = PACKAGE) -> dict[str, Path]:
    """Dotted module name -> source file, for every ``.py`` file of the package (``__init__.py``: the package)."""
    out = {}
    for f in sorted(root.rglob("*.py")):
        parts = [package, *f.relative_to(root).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = f
    return out


def import_graph(files: dict[str, Path], package: str = PACKAGE) -> dict[str, dict[str, int]]:
    """Module -> {imported package module: line of the first such import}, over every import statement of its
    source (module level and inside functions)."""
    graph = {}
    for name, path in files.items():
        is_package = path.name == "__init__.py"
        edges: dict[str, int] = {}

        def add(target: str, line: int, name: str = name, edges: dict = edges) -> None:
            while target not in files and "." in target:  # ``from .x import attr`` -> x
                target = target.rsplit(".", 1)[0]
            if target in files and target != name:
                edges.setdefault(target, line)

        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name == package or alias.name.startswith(package + "."):
                        add(alias.name, node.lineno)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".")
                    drop = node.level - 1 if is_package else node.level
                    base = base[: len(base) - drop] if drop else base
                    base = ".".join(base)
                    module = f"{base}.{node.module}" if node.module else base
                elif node.module == package or (node.module or "").startswith(package + "."):
                    module = node.module
                else:
                    continue
                for alias in node.names:  # ``from . import x``: the submodule x when there is one
                    sub = f"{module}.{alias.name}"
                    add(sub if sub in files else module, node.lineno)
        graph[name] = edges
    return graph


def find_cycle(graph: dict[str, dict[str, int]]) -> list[str] | None:
    """One import circle as ``[a, b, ..., a]``, or ``None`` (depth-first search, in sorted order)."""
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for t in sorted(graph.get(m, ())):
            if state.get(t) == "open":
                return stack[stack.index(t) :] + [t]
            if t not in state and (found := visit(t)):
                return found
        stack.pop()
        state[m] = "done"
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def layer_of(module: str) -> int | None:
    for i, members in enumerate(LAYERS.values()):
        for pattern in members:
            if module == pattern or (pattern.endswith(".*") and module.startswith(pattern[:-1])):
                return i
    return None


def _describe(cycle: list[str], graph) -> str:
    """``a:line -> b:line -> ... -> a``: each module with the line of its import of the next."""
    return " -> ".join(f"{a}:{graph[a][b]}" for a, b in zip(cycle, cycle[1:])) + f" -> {cycle[-1]}"


@pytest.fixture(scope="module")
def graph():
    return import_graph(module_files())


def test_no_import_circle(graph):
    cycle = find_cycle(graph)
    assert cycle is None, f"import circle: {_describe(cycle, graph)}"


def test_no_import_of_a_higher_layer(graph):
    names = list(LAYERS)
    unplaced = sorted(m for m in graph if layer_of(m) is None)
    assert not unplaced, f"modules in no layer of LAYERS (place them): {', '.join(unplaced)}"
    upward = [
        f"{m} ({names[layer_of(m)]}) imports {t} ({names[layer_of(t)]}) at line {line}"
        for m, edges in sorted(graph.items())
        for t, line in sorted(edges.items())
        if layer_of(t) > layer_of(m)
    ]
    assert not upward, "imports of a higher layer:\n" + "\n".join(upward)


def test_graph_sees_every_kind_of_import(tmp_path):
    """The reader itself: relative, absolute, package-level and function-level imports all become edges, and a
    circle through a function-level import is found."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("def __getattr__(name):\n    from . import a\n    return a\n")
    (pkg / "a.py").write_text("from .b import thing\nimport os\n")
    (pkg / "b.py").write_text("def f():\n    from pkg.sub import c\n")
    (pkg / "sub" / "__init__.py").write_text("from .c import x\n")
    (pkg / "sub" / "c.py").write_text("def g():\n    from .. import a\n    from ..b import f\n")
    (pkg / "d.py").write_text("from . import make\nimport pkg.sub.c\n")
    g = import_graph(module_files(pkg, "pkg"), "pkg")
    assert g == {
        "pkg": {"pkg.a": 2},
        "pkg.a": {"pkg.b": 1},
        "pkg.b": {"pkg.sub.c": 2},
        "pkg.sub": {"pkg.sub.c": 1},
        "pkg.sub.c": {"pkg.a": 2, "pkg.b": 3},
        "pkg.d": {"pkg": 1, "pkg.sub.c": 2},
    }
    assert find_cycle(g) == ["pkg.a", "pkg.b", "pkg.sub.c", "pkg.a"]
    assert find_cycle({**g, "pkg.sub.c": {}}) is None


#: what evaluating, exporting and deploying a policy is built from: never the trainer (runner, logger, PPO updates,
#: seed batching, torchrun, the training run), so that a checkpoint is evaluated the same way whoever trained it
EVALUATION = (
    "balance.player",
    "balance.evaluation",
    "balance.export",
    "balance.recording",
    "balance.deploy",
    "balance.sim2sim",
    "balance.outputs",
)
TRAINER = (
    "balance.training",
    "balance.runner",
    "balance.logger",
    "balance.fast_ppo",
    "balance.batched",
    "balance.distributed",
)


def test_evaluation_does_not_depend_on_the_trainer(graph):
    reach = {}

    def closure(m, seen):
        for dep in graph.get(m, {}):
            if dep not in seen:
                seen.add(dep)
                closure(dep, seen)
        return seen

    for m in EVALUATION:
        reach[m] = sorted(set(TRAINER) & closure(m, set()))
    bad = {m: r for m, r in reach.items() if r}
    assert not bad, f"evaluation modules reaching the trainer: {bad}"
