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


def _demo(cmu, *args):
    env = dict(os.environ, MOTION_INDEX_DATA=str(cmu))
    return subprocess.run([sys.executable, "-m", "motion_index", "demo", "--no-search", "--clips", "35_01", *args],
                          capture_output=True, text=True, env=env, timeout=300)


def test_demo_replaces_no_file_of_the_user_and_fails_in_one_line(cmu, tmp_path):
    """--out naming a user's file: it was replaced by the .blend (notes.txt became a blend file);
    a folder or a missing folder: a traceback after all the work; --technique unknown: a traceback
    after the import. Now each is refused first, in one line, and the file is left as it was."""
    notes, fake, folder = tmp_path / "notes.txt", tmp_path / "old.blend", tmp_path / "folder"
    notes.write_text("my notes\n")
    fake.write_text("not a blend\n")
    folder.mkdir()
    for out, words in ((notes, "is not a .blend file, so it is not replaced"),
                       (fake, "is not a .blend file, so it is not replaced"),
                       (folder, "is a folder"), (tmp_path / "nowhere" / "x.blend", "its folder does not exist")):
        r = _demo(cmu, "--out", out)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 1 and len(lines) == 1, r.stderr
        assert lines[0].startswith(f"motion_index demo: {out}: ") and words in lines[0] and "saved" not in r.stdout
    assert notes.read_text() == "my notes\n" and fake.read_text() == "not a blend\n" and os.listdir(folder) == []
    r = _demo(cmu, "--technique", "bogus", "--out", tmp_path / "t.blend")
    assert r.returncode == 2 and "invalid choice: 'bogus'" in r.stderr and "Traceback" not in r.stderr
    if os.path.isdir("/proc"):   # a folder no file can be made in: Blender's refusal in one line
        r = _demo(cmu, "--out", "/proc/x.blend")
        assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
        assert "motion_index demo: /proc/x.blend: not saved" in r.stderr
    blend = tmp_path / "d.blend"   # a .blend of an earlier run is replaced, as before
    for _ in range(2):
        r = _demo(cmu, "--out", blend)
        assert r.returncode == 0, r.stderr[-2000:]
    assert blend.read_bytes()[:4] in (b"BLEN", b"\x28\xb5\x2f\xfd")


def test_demo_prints_names_with_terminal_controls_escaped(cmu, tmp_path):
    """An --out folder named with an ESC sequence and a bidi override: the saved path is printed
    with them escaped (they were printed raw and could rewrite the terminal); the file is saved
    under its true name."""
    folder = tmp_path / "a\x1b[31mred\u202eb"
    folder.mkdir()
    r = _demo(cmu, "--out", folder / "x.blend")
    assert r.returncode == 0, r.stderr
    assert (folder / "x.blend").stat().st_size > 0
    for text in (r.stdout, r.stderr):
        assert "\x1b" not in text and "\u202e" not in text
    assert "a\\x1b[31mred\\u202eb" in r.stdout
