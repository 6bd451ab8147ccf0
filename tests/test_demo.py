"""`python -m motion_index demo`: the README's first command, in a subprocess as a user runs it."""

import os
import subprocess
import sys

import pytest

pytest.importorskip("bpy")


def test_demo_imports_searches_and_saves(cmu, tmp_path):
    out = tmp_path / "demo.blend"
    env = dict(os.environ, MOTION_INDEX_DATA=str(cmu), MOTION_INDEX_CACHE=str(tmp_path / "cache"))
    run = subprocess.run([sys.executable, "-m", "motion_index", "demo", "--out", str(out)],
                         capture_output=True, text=True, env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    assert out.stat().st_size > 0
    assert "3 armatures, 4 actions, 1551 frames" in run.stdout
    # the five results are printed with labels; a walk query finds walks
    lines = [l for l in run.stdout.splitlines() if l.strip()[:2].strip().isdigit() and "score" in l]
    assert len(lines) == 5 and sum(l.rstrip().endswith("walk") for l in lines) >= 4
    # the saved file reopens with the imported actions and the results on the NLA
    check = ("import bpy,sys; bpy.ops.wm.open_mainfile(filepath=sys.argv[1]);"
             "print(sorted(a.name for a in bpy.data.actions));"
             "r=[o for o in bpy.data.objects if o.animation_data and len(o.animation_data.nla_tracks)>=5];"
             "print('results', len(r))")
    reopened = subprocess.run([sys.executable, "-c", check, str(out)], capture_output=True, text=True, timeout=300)
    assert "'35_01'" in reopened.stdout and "'16_15'" in reopened.stdout, reopened.stdout + reopened.stderr
    assert "results 1" in reopened.stdout


def test_demo_without_data_says_where_to_get_it(tmp_path):
    env = dict(os.environ, MOTION_INDEX_DATA=str(tmp_path / "nowhere"))
    run = subprocess.run([sys.executable, "-m", "motion_index", "demo", "--out", str(tmp_path / "x.blend")],
                         capture_output=True, text=True, env=env, timeout=300)
    assert run.returncode != 0
    assert "mocap.cs.cmu.edu" in run.stderr and not (tmp_path / "x.blend").exists()
