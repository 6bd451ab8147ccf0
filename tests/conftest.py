"""Shared fixtures: where the real CMU data lives."""

import importlib.util
import os
import pathlib
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def data_dir():
    env = os.environ.get("MOTION_INDEX_DATA")
    return pathlib.Path(env) if env else ROOT.parent / "shared" / "cmu"


@pytest.fixture(scope="session")
def cmu():
    path = data_dir()
    if not (path / "asfamc").is_dir():
        pytest.skip(f"CMU data not found at {path} (set MOTION_INDEX_DATA)")
    return path


@pytest.fixture(scope="session")
def amc_path(cmu):
    """amc_path("35_01") -> path of that clip's AMC in the shared library."""
    def find(clip):
        return cmu / "asfamc" / clip.split("_")[0] / f"{clip}.amc"
    return find


@pytest.fixture(scope="module")
def registered():
    """The extension registered for one test module, then unregistered: bpy 4.5 hangs or crashes
    at interpreter exit while Python classes are still registered. Yields the package."""
    bpy = pytest.importorskip("bpy")
    import motion_index
    mine = not (hasattr(bpy.types.Scene, "motion_index") or hasattr(bpy.types, "IMPORT_ANIM_OT_asf_amc"))
    if mine:
        motion_index.register()
    yield motion_index
    if mine:
        motion_index.unregister()


@pytest.fixture
def empty():
    """An empty factory scene (Blender tests); yields the context."""
    bpy = pytest.importorskip("bpy")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context


@pytest.fixture(scope="session")
def walk_then_salsa(amc_path):
    """35_01 (walk) followed by frames 1-600 of 60_01 (salsa) at 30 frames/s, and the join row:
    the segmentation techniques must cut within a second of it."""
    from motion_index.indexers.motion_data import MotionData, motion_data
    from motion_index.io_amc import load_clip
    from motion_index.io_amc.rotations import make_continuous
    a = motion_data(load_clip(amc_path("35_01")), 30)
    b = motion_data(load_clip(amc_path("60_01")), 30, 1, 600)
    local = make_continuous(np.concatenate([a.local, b.local]))
    data = MotionData(a.joint_names, np.concatenate([a.positions, b.positions]), local, local, 30.0,
                      np.arange(1, len(local) + 1), a.rest_offsets, "walk+salsa")
    return data, a.frame_count


@pytest.fixture(scope="session")
def linked_library(cmu):
    """linked_library(lib, clips): a library folder at ``lib`` of symbolic links to the shared
    ``clips`` and their ASFs."""
    return lambda lib, clips: _linked_library(cmu, lib, clips)


def _linked_library(cmu, lib, clips):
    for clip in clips:
        subject = clip.split("_")[0]
        (lib / subject).mkdir(parents=True, exist_ok=True)
        if not (lib / subject / f"{subject}.asf").exists():
            (lib / subject / f"{subject}.asf").symlink_to(cmu / "asfamc" / subject / f"{subject}.asf")
        (lib / subject / f"{clip}.amc").symlink_to(cmu / "asfamc" / subject / f"{clip}.amc")
    return lib


@pytest.fixture(scope="session")
def blender_ext():
    """Blender's own extension tool (validate, build) from the bpy wheel; skipped without bpy."""
    spec = importlib.util.find_spec("bpy")
    if spec is None:
        pytest.skip("bpy not installed")
    tools = sorted(pathlib.Path(spec.origin).parent.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    assert tools, "Blender's extension tool not found in the bpy wheel"
    return tools[-1]


def _load_test_module(name, filename):
    """tests/<filename> as module ``name`` (tests import these helpers by that name: the suite runs
    with --import-mode=importlib, where tests/ is not on sys.path)."""
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, pathlib.Path(__file__).with_name(filename))
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)


_load_test_module("motion_index_test_toy", "toy_technique.py")            # a toy technique
_load_test_module("motion_index_test_variants", "acclaim_variants.py")    # the format tests' rewriters
_load_test_module("motion_index_test_library", "library_copies.py")       # small writable libraries
if importlib.util.find_spec("hypothesis") is not None:
    _load_test_module("motion_index_test_fuzz", "fuzz_edits.py")          # the fuzz tests' shared edits
