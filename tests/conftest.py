"""Shared fixtures: where the real CMU data lives."""

import os
import pathlib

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
