"""The package's import graph between modules, and any cycle in it (docs/architecture.md's before/after).

`python bench/import_graph.py [ROOT]` prints one `module -> imported module` line per edge inside the
package (imports under `if TYPE_CHECKING:` included, function-level ones too) and then the cycles.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path


def module_name(path: Path, root: Path) -> str:
    """`asp/learn/ppo.py` -> `asp.learn.ppo` (a package's __init__ is the package)."""
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def edges(root: Path) -> dict[str, set[str]]:
    """Every module of the package and the package modules it imports."""
    mods = {module_name(p, root): p for p in root.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text())):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            for name in names:
                while name and name not in mods:
                    name = name.rpartition(".")[0]
                if name and name != mod and not mod.startswith(name + "."):
                    graph[mod].add(name)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def main(root: Path) -> None:
    """Print the edges, a count, and the cycles."""
    graph = edges(root)
    for mod in sorted(graph):
        for dep in sorted(graph[mod]):
            print(f"{mod} -> {dep}")
    print(f"{sum(map(len, graph.values()))} edges between {len(graph)} modules")
    for comp in cycles(graph):
        print("cycle:", " <-> ".join(comp))


if __name__ == "__main__":
    sys.setrecursionlimit(10_000)
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "asp").resolve())
