"""Bad ASF/AMC input: real truncated files and mutations of good ones give an error naming file,
line and reason, from io_amc and through the operator, and leave bpy.data exactly as it was."""

import os
import random
import re
import shutil
import time

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from motion_index.io_amc import AcclaimError, load_clip  # noqa: E402
from motion_index.operators import anim_compat, importer  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]


@pytest.fixture
def scene(amc_path):
    """A scene that already holds an imported clip, so "unchanged" is not trivially empty."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    importer.import_clips(bpy.context, amc_path("35_01").parent / "35.asf", [amc_path("35_01")])
    bpy.data.meshes.new("a mesh")
    bpy.data.collections.new("a collection")
    return bpy.context


def snapshot():
    return {kind: sorted(i.name for i in getattr(bpy.data, kind))
            for kind in ("objects", "armatures", "actions", "meshes", "collections")}


@pytest.fixture
def good(cmu, tmp_path):
    """A private copy of subject 07 (ASF + 07_01), lines of the AMC and where its frames start."""
    src = cmu / "asfamc" / "07"
    shutil.copy(src / "07.asf", tmp_path / "07.asf")
    text = (src / "07_01.amc").read_bytes().decode("latin-1")
    lines = text.splitlines()
    heads = [i for i, line in enumerate(lines) if line.strip().isdigit()]
    return tmp_path, lines, heads


def write(folder, name, lines, newline="\n"):
    path = folder / name
    path.write_bytes((newline.join(lines) + newline).encode("latin-1"))
    return path


def assert_error(path, asf, line=None, words=(), keep_complete=False, named=None):
    """io_amc and the operator both reject ``path``; the message names file, line and reason;
    bpy.data is unchanged."""
    with pytest.raises(AcclaimError) as info:
        load_clip(path, asf, keep_complete=keep_complete)
    err = info.value
    assert os.path.basename(str(named or path)) in str(err)
    if line is not None:
        assert err.line == line and f":{line}:" in str(err), str(err)
    for w in words:
        assert w in str(err), str(err)
    before = snapshot()
    kwargs = dict(directory=str(path.parent), files=[{"name": path.name}], keep_complete=keep_complete)
    if asf is not None and os.path.dirname(str(asf)) == str(path.parent):
        kwargs["files"].append({"name": os.path.basename(str(asf))})
    with pytest.raises(RuntimeError) as op_info:
        bpy.ops.import_anim.asf_amc(**kwargs)
    assert str(err) in str(op_info.value)
    assert snapshot() == before
    return err


@pytest.mark.parametrize("name, subject, last", [("07_12_truncated", "07", 244),
                                                 ("64_golf_01_last_frame_partial", "64", 443)])
def test_real_truncated_files(cmu, tmp_path, scene, name, subject, last):
    folder = tmp_path / subject
    folder.mkdir()
    shutil.copy(cmu / "broken" / f"{name}.amc", folder / f"{name}.amc")
    shutil.copy(cmu / "asfamc" / subject / f"{subject}.asf", folder / f"{subject}.asf")
    amc = folder / f"{name}.amc"
    n_lines = len(amc.read_bytes().decode("latin-1").splitlines())
    err = assert_error(amc, folder / f"{subject}.asf", line=n_lines,
                       words=("truncated", f"last complete frame is {last}"))
    assert "ends inside frame" in err.reason
    # keep_complete: the complete frames, through io_amc and the operator
    clip = load_clip(amc, folder / f"{subject}.asf", keep_complete=True)
    assert clip.frame_count == last and not clip.complete
    before = len(bpy.data.actions)
    assert bpy.ops.import_anim.asf_amc(directory=str(folder), files=[{"name": amc.name}],
                                       keep_complete=True) == {'FINISHED'}
    action = bpy.data.actions[name]
    assert len(bpy.data.actions) == before + 1
    assert action["frame_count"] == last and not action["complete"]


def test_cut_at_random_points(good, scene):
    folder, lines, heads = good
    rng = random.Random(7)
    block = heads[1] - heads[0]
    for trial in range(5):
        # a line inside the body that is not the last bone line of its frame, cut mid-line
        while True:
            k = rng.randrange(heads[1], len(lines) - 1)
            if (k - heads[0]) % block != block - 1 and len(lines[k].strip()) > 2:
                break
        cut = rng.randrange(1, len(lines[k].rstrip()) - 1)
        mutated = lines[:k] + [lines[k][:cut]]
        path = write(folder, f"07_cut{trial}.amc", mutated)
        err = assert_error(path, folder / "07.asf")
        assert err.line is not None and err.line <= k + 1
        frame = max(i for i, h in enumerate(heads) if h <= k)  # 0-based frame being cut
        if "truncated" in err.reason:  # the last frame lacks bones or values
            assert f"last complete frame is {frame}" in err.reason
            clip = load_clip(path, folder / "07.asf", keep_complete=True)
            assert clip.frame_count == frame


def _body_line(lines, heads, frame, bone):
    start = heads[frame]
    for i in range(start + 1, heads[frame + 1]):
        if lines[i].split()[0] == bone:
            return i
    raise KeyError(bone)


@pytest.mark.parametrize("mutation, words", [
    ("text", ("'abc' is not a number",)),
    ("nan", ("non-finite",)),
    ("inf", ("non-finite",)),
    ("missing", ("lacks", "lfemur")),
    ("unknown", ("unknown bone", "lfemurX")),
    ("too_many", ("needs 3 values, found 4",)),
    ("too_few", ("needs 3 values, found 2",)),
])
def test_mutations_name_line_and_reason(good, scene, mutation, words):
    folder, lines, heads = good
    k = _body_line(lines, heads, 100, "lfemur")
    lines = list(lines)
    values = lines[k].split()
    expect_line = k + 1
    if mutation in ("text", "nan", "inf"):
        values[2] = {"text": "abc", "nan": "nan", "inf": "inf"}[mutation]
        lines[k] = " ".join(values)
    elif mutation == "missing":
        del lines[k]
        expect_line = heads[100] + 1  # the frame that lacks the bone
    elif mutation == "unknown":
        lines[k] = lines[k].replace("lfemur", "lfemurX", 1)
    elif mutation == "too_many":
        lines[k] += " 1.5"
    elif mutation == "too_few":
        lines[k] = " ".join(values[:-1])
    path = write(folder, f"07_{mutation}.amc", lines, newline="\r\n")
    assert_error(path, folder / "07.asf", line=expect_line, words=words)


def test_empty_binary_and_huge_junk(good, scene):
    folder, _, _ = good
    empty = folder / "07_empty.amc"
    empty.write_bytes(b"")
    assert_error(empty, folder / "07.asf", words=("no frames",))
    garbage = folder / "07_garbage.amc"
    garbage.write_bytes(np.random.default_rng(1).integers(0, 256, 200_000, dtype=np.uint8).tobytes())
    assert_error(garbage, folder / "07.asf", words=("binary",))
    junk = folder / "07_junk.amc"
    rng = np.random.default_rng(2)
    letters = np.frombuffer(b"abcdefghij 0123456789.-\n", dtype=np.uint8)
    junk.write_bytes(letters[rng.integers(0, len(letters), 40_000_000)].tobytes())
    t = time.perf_counter()
    assert_error(junk, folder / "07.asf", line=None)
    assert time.perf_counter() - t < 30


def test_bad_asf(good, scene, cmu):
    folder, _, _ = good
    asf_lines = (folder / "07.asf").read_bytes().decode("latin-1").splitlines()
    k = next(i for i, line in enumerate(asf_lines) if line.strip().startswith("length") and i > 20)
    bad = list(asf_lines)
    bad[k] = bad[k].replace(bad[k].split()[1], "twelve")
    sub = folder / "bad"
    sub.mkdir()
    write(sub, "07.asf", bad)
    shutil.copy(cmu / "asfamc" / "07" / "07_01.amc", sub / "07_01.amc")
    assert_error(sub / "07_01.amc", sub / "07.asf", line=k + 1, words=("'twelve'",), named="07.asf")
    cut = folder / "cut"
    cut.mkdir()
    hierarchy = next(i for i, line in enumerate(asf_lines) if line.strip().startswith(":hierarchy"))
    begin = max(i for i, line in enumerate(asf_lines[:hierarchy]) if line.strip() == "begin")
    write(cut, "07.asf", asf_lines[:begin + 3])
    shutil.copy(cmu / "asfamc" / "07" / "07_01.amc", cut / "07_01.amc")
    assert_error(cut / "07_01.amc", cut / "07.asf", line=begin + 1, words=("no 'end'",), named="07.asf")


def test_failure_while_building_removes_everything(amc_path, scene, monkeypatch):
    """A failure after the armature and some actions exist: nothing of the import remains."""
    calls = []
    real = anim_compat.add_fcurve

    def failing(*args, **kwargs):
        calls.append(1)
        if len(calls) == 150:
            raise RuntimeError("simulated failure while writing keys")
        return real(*args, **kwargs)

    monkeypatch.setattr(anim_compat, "add_fcurve", failing)
    before = snapshot()
    folder = amc_path("35_02").parent
    with pytest.raises(RuntimeError, match="simulated failure"):
        importer.import_clips(bpy.context, folder / "35.asf", [folder / "35_02.amc", folder / "35_03.amc"])
    assert snapshot() == before
    calls.clear()
    with pytest.raises(RuntimeError, match="simulated failure"):
        bpy.ops.import_anim.asf_amc(directory=str(folder),
                                    files=[{"name": "35_02.amc"}, {"name": "35_03.amc"}])
    assert snapshot() == before
    # onto an existing armature: its active action and NLA stay as they were
    obj = bpy.data.objects["35"]
    active = obj.animation_data.action
    calls.clear()
    calls.extend([1] * 140)
    with pytest.raises(RuntimeError):
        importer.import_clips(bpy.context, amc_path("35_01").parent / "35.asf",
                              [amc_path("35_02"), amc_path("35_03")], armature=obj)
    assert snapshot() == before
    assert obj.animation_data.action == active and len(obj.animation_data.nla_tracks) == 0


def test_message_regex_file_line_reason(good):
    """The message format the operator reports: '<path>:<line>: <reason>'."""
    folder, lines, heads = good
    lines = list(lines)
    k = _body_line(lines, heads, 3, "rtibia")
    lines[k] = "rtibia one"
    path = write(folder, "07_fmt.amc", lines)
    with pytest.raises(AcclaimError) as info:
        load_clip(path, folder / "07.asf")
    assert re.fullmatch(rf".*07_fmt\.amc:{k + 1}: 'one' is not a number \(bone 'rtibia'\)", str(info.value))


def scene_timing():
    s = bpy.context.scene
    return (s.render.fps, round(s.render.fps_base, 9), s.frame_start, s.frame_end)


def test_a_failed_import_of_several_skeletons_restores_the_scene_rate_and_range(cmu, tmp_path, scene):
    """The first skeleton's clips set the scene's rate and range; the second's clip does not fit
    Blender's frames, so the import fails: bpy.data and the scene's timing are as before."""
    for subject, clip in (("07", "07_01"), ("09", "09_12")):
        (tmp_path / subject).mkdir()
        for name in (f"{subject}.asf", f"{clip}.amc"):
            shutil.copy(cmu / "asfamc" / subject / name, tmp_path / subject / name)
    short = load_clip(tmp_path / "07" / "07_01.amc").frame_count
    start = importer.MAX_FRAME - short - 10       # 07_01 fits, 09_12 (16 s) does not
    before, timing = snapshot(), scene_timing()
    with pytest.raises(RuntimeError) as info:
        bpy.ops.import_anim.asf_amc(directory=str(tmp_path), frame_start=start, set_scene_fps=True,
                                    fps_mode='CUSTOM', fps=120.0,
                                    files=[{"name": "07/07_01.amc"}, {"name": "09/09_12.amc"}])
    assert "Start Frame" in str(info.value) and "outside Blender's frames" in str(info.value)
    assert "SceneError" not in str(info.value)   # a message for the user, not a type name
    assert snapshot() == before and scene_timing() == timing
    # the same import at Start Frame 1 works and sets the rate and range
    assert bpy.ops.import_anim.asf_amc(directory=str(tmp_path), frame_start=1, set_scene_fps=True,
                                       files=[{"name": "07/07_01.amc"}, {"name": "09/09_12.amc"}]) == {'FINISHED'}
    assert scene_timing()[0] == 120 and scene_timing()[3] >= load_clip(tmp_path / "09" / "09_12.amc").frame_count


def test_a_selected_file_that_does_not_exist_is_named_as_missing(good, scene):
    folder, _, _ = good
    before = snapshot()
    with pytest.raises(RuntimeError) as info:
        bpy.ops.import_anim.asf_amc(directory=str(folder), files=[{"name": "07.asf"}, {"name": "07_99.amc"}])
    assert "07_99.amc: no such file" in str(info.value)
    assert snapshot() == before


def test_a_failed_import_leaves_the_selection_and_mode_as_they_were(cmu, tmp_path, scene):
    """The first of two skeletons is built before the second fails: the user's armature is active,
    selected and in Pose mode again, as before the import (it was left in Object mode, with nothing
    active or selected)."""
    for subject, clip in (("07", "07_01"), ("09", "09_12")):
        (tmp_path / subject).mkdir()
        for name in (f"{subject}.asf", f"{clip}.amc"):
            shutil.copy(cmu / "asfamc" / subject / name, tmp_path / subject / name)
    mine = bpy.data.objects["35"]
    bpy.context.view_layer.objects.active = mine
    mine.select_set(True)
    bpy.ops.object.mode_set(mode="POSE")
    before = snapshot()
    start = importer.MAX_FRAME - load_clip(tmp_path / "07" / "07_01.amc").frame_count - 10
    with pytest.raises(RuntimeError, match="outside Blender's frames"):
        bpy.ops.import_anim.asf_amc(directory=str(tmp_path), frame_start=start, fps_mode='CUSTOM', fps=120.0,
                                    files=[{"name": "07/07_01.amc"}, {"name": "09/09_12.amc"}])
    assert snapshot() == before
    assert bpy.context.view_layer.objects.active == mine and mine.select_get() and mine.mode == "POSE"
    bpy.ops.object.mode_set(mode="OBJECT")


def test_a_folder_given_as_the_file_says_so(good, scene):
    """Import pressed in the file browser with no file chosen passes the folder."""
    folder, _, _ = good
    before = snapshot()
    with pytest.raises(RuntimeError) as info:
        bpy.ops.import_anim.asf_amc(filepath=str(folder) + os.sep)
    assert "a folder: select the .asf and .amc files in it" in str(info.value)
    assert snapshot() == before
