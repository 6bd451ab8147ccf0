"""Package hygiene: the Blender-free core stays Blender-free, caches never unpickle, the
manifest passes Blender's own validator."""

import ast
import pathlib
import subprocess
import sys
import importlib.util

import pytest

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


def test_manifest_passes_blenders_validator():
    spec = importlib.util.find_spec("bpy")
    if spec is None:
        pytest.skip("bpy not installed")
    tools = sorted(pathlib.Path(spec.origin).parent.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    assert tools, "Blender's extension tool not found in the bpy wheel"
    result = subprocess.run([sys.executable, str(tools[-1]), "validate", str(ROOT)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
