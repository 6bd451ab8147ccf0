"""Package hygiene: the Blender-free core stays Blender-free, caches never unpickle, the
manifest passes Blender's own validator."""

import ast
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _sources(*folders):
    for folder in folders:
        yield from sorted((ROOT / folder).rglob("*.py"))


def _imports(path):
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            yield (node.module or ""), node.lineno


def test_core_never_imports_blender():
    for path in _sources("io_amc", "indexers"):
        for name, line in _imports(path):
            assert name.split(".")[0] not in ("bpy", "bmesh", "mathutils", "bpy_extras"), f"{path}:{line} imports {name}"


def test_package_uses_relative_imports_only():
    for path in _sources("io_amc", "indexers", "operators", "ui"):
        for name, line in _imports(path):
            assert not name.startswith("motion_index"), f"{path}:{line}: absolute import of {name}"


def test_no_pickle_anywhere():
    for path in list(_sources("io_amc", "indexers", "operators", "ui")) + [ROOT / "cli.py"]:
        if not path.exists():
            continue
        text = path.read_text()
        for name, line in _imports(path):
            assert name.split(".")[0] not in ("pickle", "cPickle", "dill", "shelve", "joblib"), f"{path}:{line}"
        assert "allow_pickle=True" not in text, path


def test_manifest_passes_blenders_validator(blender_ext):
    result = subprocess.run([sys.executable, str(blender_ext), "validate", str(ROOT)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


PACKAGE_FILES = ("__init__.py", "cli.py", "demo.py", "__main__.py")
PACKAGE_FOLDERS = ("io_amc", "indexers", "operators", "ui")


def _module_name(path):
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_module(name):
    base = ROOT.joinpath(*name.split(".")) if name else ROOT
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def import_graph():
    """module -> {(imported module, line)} for every import inside the package, lazy (in-function)
    ones included. ``from P import n`` counts as importing P.n when that is a module, else P."""
    paths = [ROOT / f for f in PACKAGE_FILES if (ROOT / f).exists()] + list(_sources(*PACKAGE_FOLDERS))
    graph = {}
    for path in paths:
        me = _module_name(path)
        package = me if path.name == "__init__.py" else me.rpartition(".")[0]
        edges = graph.setdefault(me, set())
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not isinstance(node, ast.ImportFrom) or not node.level:
                continue  # absolute imports are of other packages (the package imports itself relatively)
            base = package.split(".") if package else []
            base = base[:len(base) - (node.level - 1)] if node.level > 1 else base
            target = ".".join(base + ([node.module] if node.module else []))
            for alias in node.names:
                sub = f"{target}.{alias.name}" if target else alias.name
                edges.add((sub if _is_module(sub) else target, node.lineno))
    return graph


def import_cycles(graph):
    """Strongly connected components with more than one module (Tarjan), or a module importing itself."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w, _ in graph.get(v, ()):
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
            if len(comp) > 1 or any(w == v for w, _ in graph.get(v, ())):
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_import_cycle_check_finds_a_planted_cycle():
    """The check itself: a two-module cycle, a self-import and an acyclic chain."""
    assert import_cycles({"a": {("b", 1)}, "b": {("a", 2)}, "c": {("a", 3)}}) == [["a", "b"]]
    assert import_cycles({"a": {("a", 1)}}) == [["a"]]
    assert import_cycles({"a": {("b", 1)}, "b": {("c", 1)}, "c": set()}) == []


def test_package_has_no_import_cycles():
    graph = import_graph()
    assert "operators.state" in graph and "indexers.registry" in graph  # the graph covers the package
    cycles = import_cycles(graph)
    detail = []
    for comp in cycles:
        for m in comp:
            detail += [f"{m} -> {w} (line {line})" for w, line in sorted(graph[m]) if w in comp]
    assert not cycles, "import cycles:\n" + "\n".join(detail)


def test_layers_import_downwards_only():
    """files -> io_amc -> indexers -> operators -> ui: no module imports a layer above its own."""
    rank = {"io_amc": 0, "indexers": 1, "operators": 2, "ui": 3}
    for module, edges in import_graph().items():
        top = module.split(".")[0]
        if top not in rank:
            continue
        for target, line in edges:
            other = target.split(".")[0]
            if other in rank:
                assert rank[other] <= rank[top], f"{module}:{line} imports {target}, a layer above it"
