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
