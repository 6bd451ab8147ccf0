"""The extension as a user gets it: the zip Blender's own builder makes from this folder, installed
into a fresh user extensions repository (``bl_ext.user_default.motion_index``) in a subprocess whose
Blender user folders are temporary (nothing of the machine's own Blender is touched)."""

import os
import pathlib
import shutil
import subprocess
import sys
import tomllib
import zipfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
# what the zip may hold at its top: the package and its manifest, nothing of the development tree
PACKAGE_TOP = {"__init__.py", "__main__.py", "cli.py", "demo.py", "README.md", "blender_manifest.toml",
               "docs", "indexers", "io_amc", "operators", "ui"}


def _build(tool, source, out):
    out.mkdir(parents=True, exist_ok=True)
    result = subprocess.run([sys.executable, str(tool), "build", "--source-dir", str(source),
                             "--output-dir", str(out)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    (zip_path,) = out.glob("*.zip")
    return zip_path


@pytest.fixture(scope="module")
def built_zip(tmp_path_factory, blender_ext):
    """The zip built from a copy of this folder with what a development checkout gathers planted
    in it: a worktree's .git file, hypothesis' and pytest's folders, byte code."""
    source = tmp_path_factory.mktemp("src") / "motion_index"
    shutil.copytree(ROOT, source, symlinks=True,
                    ignore=shutil.ignore_patterns(".venv*", "dist", "wheels", "__pycache__", ".git", ".hypothesis"))
    (source / ".git").write_text("gitdir: /somewhere/.git/worktrees/motion_index\n")
    for planted in (".hypothesis/constants/0123", ".pytest_cache/v/cache/lastfailed",
                    "ui/__pycache__/panels.cpython-311.pyc", "tests/__pycache__/x.pyc", ".ruff_cache/x"):
        (source / planted).parent.mkdir(parents=True, exist_ok=True)
        (source / planted).write_bytes(b"x")
    return _build(blender_ext, source, tmp_path_factory.mktemp("dist"))


def test_zip_holds_the_package_only(built_zip, blender_ext):
    names = zipfile.ZipFile(built_zip).namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops <= PACKAGE_TOP, f"not part of the extension: {sorted(tops - PACKAGE_TOP)}"
    assert {"__init__.py", "blender_manifest.toml", "operators", "ui", "io_amc", "indexers"} <= tops
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
    result = subprocess.run([sys.executable, str(blender_ext), "validate", str(built_zip)],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_manifest_says_files_are_written():
    """The index cache is written (and `evaluate` writes reports): the permission's reason says so."""
    manifest = tomllib.loads((ROOT / "blender_manifest.toml").read_text())
    reason = manifest["permissions"]["files"].lower()
    assert "read" in reason and "write" in reason, reason
    assert "wheels" not in manifest  # none bundled: the extension needs only numpy, which Blender ships


INSTALLED = r'''
import importlib.abc, os, pathlib, sys

ZIP, LIB, CLIP = sys.argv[1:4]


class Refuse(importlib.abc.MetaPathFinder):
    """No scipy (Blender bundles numpy only) and no absolute import of the development copy."""

    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in ("scipy", "motion_index"):
            raise ImportError(f"{name} is not importable here")
        return None


sys.meta_path.insert(0, Refuse())
import bpy

MOD = "bl_ext.user_default.motion_index"


def snapshot():
    t = bpy.types
    handlers = {h: len(getattr(bpy.app.handlers, h)) for h in dir(bpy.app.handlers)
                if isinstance(getattr(bpy.app.handlers, h), list)}
    menu = [f for f in t.TOPBAR_MT_file_import._dyn_ui_initialize() if "motion_index" in getattr(f, "__module__", "")]
    kc = bpy.context.window_manager.keyconfigs.addon
    return {"classes": sorted(n for n in dir(t) if n.startswith(("MOTION", "IMPORT_ANIM_OT_asf", "IO_FH_acclaim"))),
            "scene": hasattr(t.Scene, "motion_index"),
            "wm": sorted(n for n in dir(t.WindowManager) if "motion" in n.lower()),
            "handlers": handlers, "menu": len(menu),
            "keymap_items": sum(len(k.keymap_items) for k in kc.keymaps) if kc else 0}


before = snapshot()
assert bpy.ops.extensions.package_install_files(filepath=ZIP, repo="user_default", enable_on_install=True) == {"FINISHED"}
assert MOD in bpy.context.preferences.addons, [a.module for a in bpy.context.preferences.addons]
package = pathlib.Path(sys.modules[MOD].__file__).parent
assert package == pathlib.Path(bpy.utils.user_resource("EXTENSIONS"), "user_default", "motion_index"), package
assert not [m for m in sys.modules if m.split(".")[0] in ("motion_index", "scipy")]
enabled = snapshot()
assert enabled["scene"] and enabled["menu"] == 1 and "MOTION_INDEX_OT_search" in enabled["classes"], enabled
assert {"build_index", "search", "splice", "preview"} <= set(dir(bpy.ops.motion_index))

assert bpy.ops.import_anim.asf_amc(filepath=CLIP) == {"FINISHED"}
assert bpy.context.active_object.animation_data.action is not None

build = sys.modules[MOD + ".operators.build_index"]
mi = bpy.context.scene.motion_index
mi.library_path = LIB
mi.technique = "features"
cache = pathlib.Path(build.cache_dir(mi, LIB))
user = pathlib.Path(bpy.utils.extension_path_user(MOD))
assert user in cache.parents and package not in cache.parents, (cache, package)

# the command line inside Blender (``blender -c motion_index``) fills the cache the panel reads
cli = sys.modules[MOD + ".operators.cli_command"]
assert cli.run(["index", "--library", LIB, "--technique", "features", "--workers", "1"]) == 0
assert (cache / "catalogue.sqlite").is_file(), sorted(str(p) for p in user.rglob("*"))[:5]
assert not (pathlib.Path(os.environ["XDG_CACHE_HOME"]) / "motion_index").exists()

assert bpy.ops.motion_index.build_index() == {"FINISHED"}
assert mi.index_clips >= 3, mi.index_clips
mi.query_source = "ACTION"
mi.top_k = 3
assert bpy.ops.motion_index.search() == {"FINISHED"}
assert len(mi.results) == 3, len(mi.results)
mi.technique = "dtw_3d"
assert bpy.ops.motion_index.build_index() == {"FINISHED"}
assert bpy.ops.motion_index.search() == {"FINISHED"} and len(mi.results) == 3
shipped = {n.rstrip("/") for n in __import__("zipfile").ZipFile(ZIP).namelist()}
written = [p for p in package.rglob("*") if p.is_file() and "__pycache__" not in p.parts
           and str(p.relative_to(package)) not in shipped]
assert not written, written   # nothing is written into the extension's folder (an update replaces it)

for _ in range(2):
    bpy.ops.preferences.addon_disable(module=MOD)
    assert snapshot() == before, (snapshot(), before)
    assert not bpy.app.timers.is_registered(sys.modules[MOD + ".operators.build_index"]._poll_job)
    assert sys.modules[MOD + ".operators.cli_command"]._handle is None
    bpy.ops.preferences.addon_enable(module=MOD)
    assert snapshot() == enabled, (snapshot(), enabled)
bpy.ops.preferences.addon_disable(module=MOD)
print("INSTALLED OK")
'''


@pytest.mark.slow
@pytest.mark.blender
def test_installed_extension(built_zip, linked_library, tmp_path):
    """Install, register as bl_ext.user_default.motion_index without scipy, import, index and search
    (panel and command line share the cache in the extension's user folder), then disable and enable
    twice: nothing left behind, nothing doubled."""
    lib = linked_library(tmp_path / "lib", ["35_01", "35_02", "35_03", "35_04"])
    user = tmp_path / "user"
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(user / "home"),
           "XDG_CACHE_HOME": str(user / "xdg"), "BLENDER_USER_RESOURCES": str(user / "resources"),
           "BLENDER_USER_CONFIG": str(user / "config"), "BLENDER_USER_SCRIPTS": str(user / "scripts")}
    for folder in env.values():
        if folder.startswith(str(user)):
            os.makedirs(folder)
    script = tmp_path / "installed.py"
    script.write_text(INSTALLED)
    result = subprocess.run([sys.executable, str(script), str(built_zip), str(lib), str(lib / "35" / "35_01.amc")],
                            capture_output=True, text=True, env=env, timeout=600)
    assert result.returncode == 0 and "INSTALLED OK" in result.stdout, result.stdout[-3000:] + result.stderr[-3000:]
