"""The layering contract of the package: imports point down the layers, never up, and the import
graph of `src/npvdqn` has no cycle. The graph is read from the source with `ast`, so an import
inside a function counts like one at the top of a module (no local import can hide a cycle).

Layers, lowest first (a module may import its own layer and the layers below it). A layer
names modules or folders; a module belongs to the longest name that holds it (`io.render` is in
layer 6 although the rest of `io` is in layer 5):

| layer | modules | what |
| --- | --- | --- |
| 0 | errors, util | leaf helpers (the compilation cache, a folder's lock, reaching a Ray cluster) |
| 1 | envs | JAX environments, the env-name registry |
| 2 | config | the frozen Config |
| 3 | core | the maths: losses, targets, selection, networks, replay, schedules, agent |
| 4 | runners | one training step, the greedy loop, compiled / parallel / host runners, sizes |
| 5 | io (tables, divergence, provenance, summary, folders, checkpoint) | run files, states |
| 6 | api, policy, io.render, io.tensorboard | train / resume, saved agents, GIFs, logging |
| 7 | experiments | the paper's experiments, the studies' suites and agents (`presets`) |
| 8 | analysis | statistics, report, figures: they read run folders and never train |
| 9 | jobs (reproduce, sweep, study, powered, bench) | the jobs |
| 10 | cli, the package itself | the command line, `import npvdqn` |

The package's root holds only the public face (api, policy, config, errors, cli).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "npvdqn"

LAYERS = [
    ("errors", "util"),
    ("envs",),
    ("config",),
    ("core",),
    ("runners",),
    ("io",),
    ("api", "policy", "io.render", "io.tensorboard"),
    ("experiments",),
    ("analysis",),
    ("jobs",),
    ("cli", ""),  # "": the package's own __init__
]
PUBLIC_FACE = {"api", "policy", "config", "errors", "cli", ""}
# Beyond the layers: the analysis never trains, and nothing but the analysis draws figures.
FORBIDDEN = [("npvdqn.analysis", ("npvdqn.api", "npvdqn.runners", "npvdqn.core",
                                  "npvdqn.io.checkpoint"))]
ONLY_THE_ANALYSIS_IMPORTS = "matplotlib"


def module_name(path: Path) -> str:
    parts = ("npvdqn", *path.relative_to(PACKAGE).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(path): path for path in sorted(PACKAGE.rglob("*.py"))}


def imports_of(path: Path, known: set[str]) -> set[str]:
    """Every module `path` imports, at any depth of its code (functions included)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert not node.level, f"{path}:{node.lineno}: use an absolute import"
            base = node.module
            for alias in node.names:
                child = f"{base}.{alias.name}"
                found.add(child if child in known else base)
    return found


def graph() -> dict[str, set[str]]:
    found = modules()
    known = set(found)
    return {name: {target for target in imports_of(path, known) if target in known} - {name}
            for name, path in found.items()}


def layer_of(name: str) -> int:
    relative = name.removeprefix("npvdqn").removeprefix(".")
    found = [(len(member), index) for index, members in enumerate(LAYERS) for member in members
             if relative == member or (member and relative.startswith(f"{member}."))]
    assert found, f"{name} is in no layer: add it to LAYERS in {__file__}"
    return max(found)[1]


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """A cycle of the graph as a list of modules, or None (depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for target in sorted(edges.get(node, ())):
            if state.get(target) == 1:
                return path[path.index(target):] + [target]
            if target not in state and (cycle := visit(target)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_graph_sees_function_local_imports_and_refuses_relative_ones(tmp_path):
    known = {"npvdqn.a", "npvdqn.b", "npvdqn.c"}
    source = tmp_path / "x.py"
    source.write_text("from npvdqn.a import f\n\ndef g():\n    from npvdqn import b\n"
                      "    import npvdqn.c\n")
    assert imports_of(source, known) == {"npvdqn.a", "npvdqn.b", "npvdqn.c"}
    source.write_text("def g():\n    from . import a\n")
    with pytest.raises(AssertionError, match="absolute import"):
        imports_of(source, known)


def test_find_cycle_finds_one_and_only_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


def test_the_import_graph_has_no_cycle():
    assert find_cycle(graph()) is None


def test_every_module_is_in_a_layer():
    for name in modules():
        layer_of(name)


def test_a_module_belongs_to_the_longest_layer_name_that_holds_it():
    assert layer_of("npvdqn.io.render") == 6
    assert layer_of("npvdqn.io.folders") == layer_of("npvdqn.io") == 5
    assert layer_of("npvdqn.experiments.presets") == 7 and layer_of("npvdqn.jobs.sweep") == 9
    assert layer_of("npvdqn") == layer_of("npvdqn.cli") == 10
    with pytest.raises(AssertionError, match="in no layer"):
        layer_of("npvdqn.iox")  # a prefix of a name is not the name's folder


def test_the_package_root_holds_only_the_public_face():
    root = {path.stem if path.stem != "__init__" else "" for path in PACKAGE.glob("*.py")}
    assert root == PUBLIC_FACE, f"move {sorted(root - PUBLIC_FACE)} into a folder"


def test_imports_point_down_the_layers():
    upward = [f"{source} (layer {layer_of(source)}) imports {target} (layer {layer_of(target)})"
              for source, targets in graph().items() for target in sorted(targets)
              if layer_of(target) > layer_of(source)]
    assert not upward, "\n".join(upward)


@pytest.mark.parametrize("source, banned", FORBIDDEN)
def test_the_analysis_never_trains(source, banned):
    bad = [f"{name} imports {target}" for name, targets in graph().items()
           if name.startswith(source) for target in targets if target.startswith(banned)]
    assert not bad, "\n".join(bad)


def test_only_the_analysis_draws_figures():
    everything = set(modules())
    bad = [name for name, path in modules().items() if not name.startswith("npvdqn.analysis")
           and any(target.split(".")[0] == ONLY_THE_ANALYSIS_IMPORTS
                   for target in imports_of(path, everything))]
    assert not bad, bad


def test_no_module_imports_another_modules_private_name():
    known = set(modules())
    found = []
    for name, path in modules().items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("npvdqn"):
                found += [f"{name} imports {node.module}.{alias.name}" for alias in node.names
                          if alias.name.startswith("_") and not alias.name.startswith("__")
                          and node.module != name and node.module in known]
    assert not found, found
