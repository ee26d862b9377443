"""The package map of DESIGN §4: packages depend on each other in one direction only.

Every import of a ``doppler_cli`` module counts, the lazy ones inside functions too (a lazy
import is still a dependency: it only moves the cost to the first call).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "doppler_cli"

# The intended layers, lowest first: a node may import only nodes of earlier layers (and
# itself). Top-level modules are nodes of their own.
LAYERS: list[set[str]] = [
    {"errors"},
    {"console", "runtime", "ltl"},
    {"artifacts"},
    {"envs"},
    {"models"},
    {"learn"},
    {"planning"},
    {"evaluation"},
    {"commands"},
    {"cli"},
    {"__main__"},
]


def _node(parts: tuple[str, ...]) -> str:
    """The graph node of a module path inside doppler_cli (a package, or a top module)."""
    head = parts[0]
    return head[:-3] if head.endswith(".py") else head


def _imports(path: Path) -> set[str]:
    """The doppler_cli nodes that ``path`` imports (absolute and relative imports)."""
    rel = path.relative_to(ROOT).parts
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(rel[:-1])[: len(rel) - node.level]
                module = ".".join(["doppler_cli", *base, *([node.module] if node.module else [])])
                if not base and node.module is None:
                    names = [f"doppler_cli.{a.name}" for a in node.names]
                else:
                    names = [module]
            elif node.module:
                names = [node.module]
                if node.module == "doppler_cli":
                    names = [f"doppler_cli.{a.name}" for a in node.names]
        for name in names:
            bits = name.split(".")
            if bits[0] == "doppler_cli" and len(bits) > 1:
                is_module = (ROOT / bits[1]).is_dir() or (ROOT / f"{bits[1]}.py").is_file()
                out.add(bits[1] if is_module else "__init__")  # e.g. __version__
    return out


def package_graph() -> dict[str, set[str]]:
    """node -> the other nodes it imports."""
    graph: dict[str, set[str]] = {}
    for path in sorted(ROOT.rglob("*.py")):
        node = _node(path.relative_to(ROOT).parts)
        if node == "__init__":
            continue
        graph.setdefault(node, set()).update(_imports(path) - {node, "__init__"})
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (found := visit(m)):
                return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (found := visit(n)):
            return found
    return None


def test_the_package_graph_has_no_cycle() -> None:
    cycle = _cycle(package_graph())
    assert cycle is None, "import cycle between packages: " + " -> ".join(cycle or [])


def test_every_node_has_a_layer() -> None:
    known = set().union(*LAYERS)
    assert set(package_graph()) <= known, set(package_graph()) - known


@pytest.mark.parametrize("node", sorted(set().union(*LAYERS)))
def test_a_package_imports_only_lower_layers(node: str) -> None:
    graph = package_graph()
    if node not in graph:
        pytest.skip(f"{node} does not exist")
    level = next(i for i, layer in enumerate(LAYERS) if node in layer)
    allowed = set().union(*LAYERS[:level])
    assert graph[node] <= allowed, f"{node} imports {sorted(graph[node] - allowed)}"


def test_the_checker_sees_a_cycle() -> None:
    # The checker itself, on a graph made by hand: a -> b -> c -> a.
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None
