"""The layers are a test (docs/architecture.md, "Layers"): every import inside the package, at the top of
a module or inside a function, goes down the house or stays in its layer; the method, the codec and the
file formats do not import one another; the imports that run when a module loads make no cycle."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "meshlab_motion"

#: docs/architecture.md's picture, bottom up: module (or package) prefixes per layer. The longest prefix
#: names a module's layer (``exchange.atomic`` is a value helper, the rest of ``exchange`` a sibling).
LAYERS = [
    ("base", ["errors"]),
    ("values", ["sequence", "validation", "extras", "exchange.atomic"]),
    ("stages", ["clean", "motion", "temporal", "spatial", "gft", "basis_store", "metrics", "parallel",
                "vis.colormap"]),
    ("the three", ["exchange", "method", "codec"]),
    ("jobs", ["pipeline", "batch", "annotate", "fields", "meshset", "summary", "vis"]),
    ("front ends", ["cli", "vis.gui", "__main__", ""]),  # "": the package's __init__
]
SIBLINGS = "the three"


def _modules() -> dict[str, Path]:
    out = {}
    for p in PACKAGE.rglob("*.py"):
        parts = list(p.relative_to(PACKAGE).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _layer(module: str) -> tuple[int, str]:
    """``(layer index, prefix)`` of the longest prefix naming ``module``."""
    best = None
    for i, (_, prefixes) in enumerate(LAYERS):
        for pre in prefixes:
            if module == pre or (pre and module.startswith(pre + ".")):
                if best is None or len(pre) > len(best[1]):
                    best = (i, pre)
    return best


def _imports(module: str, path: Path, modules: dict, top_only: bool = False):
    """``(line, imported module)`` of every import of the package in ``path`` (a name imported from a
    module counts as that module)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    nodes = tree.body if top_only else ast.walk(tree)
    for node in nodes:
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package.split(".") if package else []
            base = base[: len(base) - node.level + 1] if node.level > 1 else base
            where = ".".join(base + ([node.module] if node.module else []))
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("meshlab_motion"):
            where = node.module.removeprefix("meshlab_motion").lstrip(".")
        else:
            continue
        for alias in node.names:
            name = f"{where}.{alias.name}".lstrip(".")
            yield node.lineno, name if name in modules else where


def test_no_import_runs_up_the_house_or_across_the_siblings():
    modules = _modules()
    bad = []
    for module, path in sorted(modules.items()):
        here, pre_here = _layer(module)
        for line, target in _imports(module, path, modules):
            there, pre_there = _layer(target)
            name = LAYERS[here][0]
            if there > here:
                bad.append(f"{path.name}:{line} {module} ({name}) imports {target} ({LAYERS[there][0]})")
            elif there == here and name == SIBLINGS and pre_here != pre_there:
                bad.append(f"{path.name}:{line} {module} imports its sibling {target}")
    assert not bad, "\n".join(bad)


def test_module_level_imports_make_no_cycle():
    modules = _modules()
    graph = {m: {t for _, t in _imports(m, p, modules, top_only=True) if t in modules and t != m}
             for m, p in modules.items()}
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                return path[path.index(t):] + [t]
            if t not in state and (cycle := visit(t)):
                return cycle
        path.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            cycle = visit(m)
            assert cycle is None, " -> ".join(cycle)


def test_the_table_knows_every_module_and_catches_an_upward_import():
    assert all(_layer(m) is not None for m in _modules())
    assert _layer("codec.decode")[0] < _layer("pipeline")[0] < _layer("cli.compress")[0]
    assert _layer("exchange.atomic")[0] < _layer("codec.encode")[0] == _layer("exchange.load")[0]
    assert _layer("vis.colormap")[0] < _layer("fields")[0] < _layer("vis.gui.state")[0]
