"""The plugin's import graph, read from the source with ``ast`` (nothing is
imported): every ``import`` and ``from ... import``, in-function ones included,
resolved to the plugin's own modules. ``tests/test_architecture.py`` checks the
layering rules of DESIGN.md on it; run this file to print what breaks them:

    .venv/bin/python tests/architecture.py
"""
from __future__ import annotations

import ast
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("algorithms", "models", "capture", "processing_provider", "plugin")
CLASS_NAMES = ("other", "road", "sidewalk", "building", "vegetation", "crosswalk")
CLASS_TABLE_MODULE = "algorithms.classes"

# The layers, lowest first: a module may import only from its own layer or a
# lower one. Inside algorithms/, the real pipeline sits below the simulator,
# and street2sat and street2gis are peers that never import each other.
_LAYERS = [
    ("algorithms", 0),
    ("algorithms.simulation", 1),
    ("models", 2),
    ("capture", 2),
    ("processing_provider", 3),
    ("plugin", 4),
]
PEERS = [("algorithms.street2sat", "algorithms.street2gis"), ("models", "capture")]


@dataclass(frozen=True)
class Edge:
    source: str        # importing module, dotted from the plugin root
    target: str        # imported plugin module
    names: tuple       # names taken with ``from target import ...``
    line: int


def module_name(path):
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def source_files():
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            yield path


def _known_modules():
    return {module_name(p) for p in source_files()}


def _resolve(source, is_package, node):
    """Dotted plugin-relative name of what ``node`` imports, or None when it is
    not the plugin's (absolute imports of numpy, qgis, ...)."""
    if isinstance(node, ast.ImportFrom) and node.level:
        base = source.split(".") if is_package else source.split(".")[:-1]
        base = base[:len(base) - (node.level - 1)]
        return ".".join(base + ([node.module] if node.module else []))
    return None  # the plugin imports itself only relatively


def edges():
    known = _known_modules()
    result = []
    for path in source_files():
        source = module_name(path)
        tree = ast.parse(path.read_text(), filename=str(path))
        is_package = path.name == "__init__.py"
        for node in ast.walk(tree):
            if not isinstance(node, ast.ImportFrom):
                continue
            target = _resolve(source, is_package, node)
            if target is None:
                continue
            names = tuple(a.name for a in node.names)
            submodules = [f"{target}.{n}" for n in names if f"{target}.{n}" in known]
            if submodules:
                for sub in submodules:
                    result.append(Edge(source, sub, (), node.lineno))
                rest = tuple(n for n in names if f"{target}.{n}" not in known)
                if rest:
                    result.append(Edge(source, target, rest, node.lineno))
            else:
                result.append(Edge(source, target, names, node.lineno))
    return result


def layer(module):
    best, rank = None, None
    for prefix, level in _LAYERS:
        if module == prefix or module.startswith(prefix + "."):
            if best is None or len(prefix) > len(best):
                best, rank = prefix, level
    return rank


def _top(module):
    return module.split(".")[0]


def _package(module, known_packages):
    return module if module in known_packages else module.rsplit(".", 1)[0]


def cycles(all_edges):
    """Strongly connected components of more than one module (Tarjan)."""
    graph = defaultdict(set)
    for e in all_edges:
        if e.source != e.target:
            graph[e.source].add(e.target)
    index, low, stack, on_stack, result = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                result.append(sorted(component))

    for v in list(graph):
        if v not in index:
            visit(v)
    return result


def upward_imports(all_edges):
    bad = []
    for e in all_edges:
        src, dst = layer(e.source), layer(e.target)
        if src is not None and dst is not None and dst > src:
            bad.append(e)
            continue
        for a, b in PEERS:
            if (e.source.startswith(a) and e.target.startswith(b)) or \
               (e.source.startswith(b) and e.target.startswith(a)):
                bad.append(e)
    return bad


def _private(name):
    return name.startswith("_") and not name.startswith("__")


def _module_aliases(tree, source, is_package, known):
    """{local name: plugin module} for ``from .. import session as ses``."""
    aliases = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            target = _resolve(source, is_package, node)
            for a in node.names:
                if f"{target}.{a.name}" in known:
                    aliases[a.asname or a.name] = f"{target}.{a.name}"
    return aliases


def private_cross_package(all_edges):
    """``from x import _y`` and ``x._y`` where x is another package's module."""
    packages = {module_name(p) for p in source_files() if p.name == "__init__.py"}
    bad = []
    for e in all_edges:
        if any(_private(n) for n in e.names) and _package(e.source, packages) != _package(e.target, packages):
            bad.append(e)
    known = _known_modules()
    for path in source_files():
        source = module_name(path)
        tree = ast.parse(path.read_text(), filename=str(path))
        aliases = _module_aliases(tree, source, path.name == "__init__.py", known)
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and _private(node.attr) and \
                    isinstance(node.value, ast.Name) and node.value.id in aliases:
                target = aliases[node.value.id]
                if _package(source, packages) != _package(target, packages):
                    bad.append(Edge(source, target, (node.attr,), node.lineno))
    return bad


def class_tables():
    """Literals (dict, list, tuple, set) holding four or more class names
    outside the class module: a class table typed again."""
    found = []
    for path in source_files():
        if module_name(path) == CLASS_TABLE_MODULE:
            continue
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Dict):
                items = list(node.keys) + list(node.values)
            elif isinstance(node, (ast.List, ast.Tuple, ast.Set)):
                items = node.elts
            else:
                continue
            names = {i.value for i in items if isinstance(i, ast.Constant) and i.value in CLASS_NAMES}
            if len(names) >= 4:
                found.append((module_name(path), node.lineno))
    return found


def report():
    all_edges = edges()
    lines = []
    for c in cycles(all_edges):
        lines.append("cycle: " + " -> ".join(c))
    for e in upward_imports(all_edges):
        lines.append(f"upward: {e.source}:{e.line} imports {e.target}")
    for e in private_cross_package(all_edges):
        lines.append(f"private: {e.source}:{e.line} takes {e.names} from {e.target}")
    for module, line in class_tables():
        lines.append(f"class table: {module}:{line}")
    return lines


if __name__ == "__main__":
    print("\n".join(report()) or "clean")
