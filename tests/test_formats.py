"""ASF/AMC as other labs and tools write them (HDM05, mocapPlayer, pose-estimation tools,
hand-made skeletons, NaturalMotion endorphin), each made here from a real CMU clip so that the
variant must give the original's joint positions (to 1e-9 m), plus skeleton lookup and frame rates."""

import os

import numpy as np
import pytest

from motion_index.io_amc import AcclaimError, find_asf, load_clip, parse_amc, parse_asf, read_asf
from motion_index.io_amc.frame_rate import clip_fps, name_fps
from motion_index.io_amc.units import auto_scale, rest_height, size_warning
from motion_index.indexers.motion_data import motion_data

import motion_index_test_variants as var  # noqa: E402  (loaded by conftest.py)

EXACT_M = 1e-9


def write(folder, name, text):
    path = folder / name
    path.write_text(text, encoding="latin-1")
    return path


@pytest.fixture(scope="module")
def original(cmu):
    clip = load_clip(cmu / "asfamc" / "35" / "35_01.amc")
    return clip, var.positions_by_name(clip)


@pytest.mark.parametrize("word, factor", [("m", var.CMU_M), ("cm", 100 * var.CMU_M),
                                          ("mm", 1000 * var.CMU_M), ("in", 1 / 0.45)])
def test_unit_words_give_the_same_joint_positions(cmu, tmp_path, original, word, factor):
    asf, amc = var.in_units(*var.cmu_text(cmu, "35_01"), word, factor)
    write(tmp_path, "35.asf", asf)
    clip = load_clip(write(tmp_path, "35_01.amc", amc))
    skel = clip.skeleton
    assert skel.length_unit == word and skel.mass_unit == "kg"
    assert skel.meters_per_unit == pytest.approx(var.CMU_M / factor)
    assert var.max_difference(var.positions_by_name(clip), original[1]) < EXACT_M
    assert size_warning(skel, skel.meters_per_unit, "Auto") is None


@pytest.mark.parametrize("spelled, word", [("meters", "m"), ("Metre", "m"), ("centimetres", "cm"),
                                           ("millimeter", "mm"), ("inches", "in"), ("IN", "in")])
def test_spelled_out_length_units(spelled, word):
    skel = parse_asf(f":units\n  length {spelled}\n:bonedata\n begin\n name a\n end\n", "s.asf")
    assert skel.length_unit == word


def test_unknown_unit_word_names_line_and_choices():
    text = ":units\n  mass 1\n  length furlong\n:bonedata\n begin\n name a\n end\n"
    with pytest.raises(AcclaimError) as err:
        parse_asf(text, "u.asf")
    assert err.value.line == 3 and "'furlong'" in err.value.reason and "m, cm, mm, in" in err.value.reason


def test_pose_tool_asf_tabs_documentation_fps_child_first_hierarchy(cmu, tmp_path, original):
    asf, amc = var.in_units(*var.cmu_text(cmu, "35_01"), "m", var.CMU_M)
    asf = var.pose_tool_style(asf)
    assert "\t" in asf and ":documentation\tfps:30" in asf
    hier = asf.split(":hierarchy")[1]
    assert hier.index("rhand\trfingers") < hier.index("root\tlhipjoint")  # children first indeed
    assert asf.index("name\trfingers") < asf.index("name\trhand") < asf.index("name\tlhipjoint")
    write(tmp_path, "pose.asf", asf)
    clip = load_clip(write(tmp_path, "take.amc", amc))
    assert clip.fps == 30.0 and "fps:30" in clip.fps_source
    assert sorted(clip.joint_names) == sorted(original[0].joint_names)
    parents = clip.rest.parents
    assert all(parents[j] < j for j in range(1, len(parents)))  # parents before children
    assert var.max_difference(var.positions_by_name(clip), original[1]) < EXACT_M
    # the index takes the true rate: 30 frames/s is not resampled, 120 is (every 4th frame)
    assert motion_data(clip).frame_count == clip.frame_count
    assert motion_data(original[0]).frame_count == (original[0].frame_count + 3) // 4


@pytest.mark.parametrize("doc, fps", [("fps:30", 30.0), ("  fps 60", 60.0), ("captured at 50 fps", 50.0),
                                      ("frame rate: 24", 24.0), ("no rate here, 35 markers", 120.0)])
def test_frame_rate_from_documentation(cmu, doc, fps):
    asf, _ = var.cmu_text(cmu, "35_01")
    asf = asf.replace(":documentation", ":documentation\n " + doc, 1)
    skel = parse_asf(asf, "x.asf")
    assert clip_fps(skel, "35_01.amc")[0] == fps


@pytest.mark.parametrize("doc, fps", [
    # a rate in Hz where the words say it is the capture rate
    ("captured at 60 Hz", 60.0), ("sampled at 60Hz", 60.0), ("60 Hz capture", 60.0), ("frame rate: 60 Hz", 60.0),
    ("frame rate of 100 Hz", 100.0), ("sampling rate 240 Hz", 240.0), ("recorded at 30Hz with 12 cameras", 30.0),
    ("120 Hz motion capture, Vicon", 120.0), ("Sampling frequency: 50 Hz", 50.0),
    # filter cut-offs and a bare Hz are not the rate: the CMU rate stays
    ("filtered at 6 Hz", 120.0), ("low-pass 10Hz", 120.0), ("Butterworth 6 Hz filter", 120.0),
    ("cut-off frequency 6 Hz", 120.0), ("mains 50 Hz", 120.0), ("lowpass filter, 8 Hz cutoff", 120.0),
    # one line with both: the rate
    ("low-pass filtered at 6 Hz, captured at 60 Hz", 60.0),
])
def test_frame_rate_in_hz_only_where_it_is_the_capture_rate(cmu, doc, fps):
    asf, _ = var.cmu_text(cmu, "35_01")
    skel = parse_asf(asf.replace(":documentation", ":documentation\n " + doc, 1), "x.asf")
    assert clip_fps(skel, "35_01.amc")[0] == fps


def test_a_documentation_block_with_a_cut_off_and_a_rate_gives_the_rate(cmu):
    """The cut-off comes first and is no rate; the line that states the rate is named."""
    asf, _ = var.cmu_text(cmu, "35_01")
    doc = "\n Data low-pass filtered (Butterworth, 6 Hz cut-off)\n markers: 41\n Vicon, sampled at 60Hz\n"
    skel = parse_asf(asf.replace(":documentation", ":documentation" + doc, 1), "x.asf")
    fps, where = clip_fps(skel, "35_01.amc")
    line = next(n for n, text in skel.documentation_lines if "sampled" in text)
    assert fps == 60.0 and where.startswith(f"x.asf line {line} ") and "sampled at 60Hz" in where


@pytest.mark.parametrize("name, fps", [("HDM_bd_01-01_01_120.amc", 120.0), ("HDM_bd_01-01_01_60.amc", 60.0),
                                       ("walk_take_30.amc", 30.0), ("35_30.amc", None), ("35_60.amc", None),
                                       ("x_y_07.amc", None), ("64_golf_01_last_frame_partial.amc", None)])
def test_frame_rate_from_file_name_suffix(name, fps):
    got = name_fps(name)
    assert (got[0] if got else None) == fps


def test_file_name_rate_reaches_the_clip_and_documentation_wins(cmu, tmp_path):
    asf, amc = var.cmu_text(cmu, "35_01")
    write(tmp_path, "HDM_bd.asf", asf)
    clip = load_clip(write(tmp_path, "HDM_bd_01-01_01_60.amc", amc))
    assert clip.fps == 60.0 and "_60" in clip.fps_source
    assert motion_data(clip).frame_count == (clip.frame_count + 1) // 2
    write(tmp_path, "HDM_bd.asf", asf.replace(":documentation", ":documentation fps 30", 1))
    assert load_clip(tmp_path / "HDM_bd_01-01_01_60.amc").fps == 30.0
    assert load_clip(cmu / "asfamc" / "35" / "35_30.amc").fps == 120.0


@pytest.mark.parametrize("dofless", [False, True])
def test_forced_3dof_amc_gives_the_same_motion(cmu, tmp_path, original, dofless):
    asf, amc = var.cmu_text(cmu, "35_01")
    forced = var.forced_3dof(asf, amc, dofless=dofless)
    lines = forced.splitlines()
    assert ":FORCE-ALL-JOINTS-BE-3DOF" in lines and ("lhipjoint 77.5 77.5 77.5" in lines) == dofless
    plain, first = (dict(var.amc_frames(text)[1][0][1]) for text in (amc, forced))
    assert first["lfoot"] == plain["lfoot"] + [77.5]  # dof rx rz, then the missing ry
    assert first["lclavicle"] == plain["lclavicle"] + [77.5] and first["lwrist"][1:] == [77.5, 77.5]
    write(tmp_path, "35.asf", asf)
    clip = load_clip(write(tmp_path, "35_01.amc", forced))
    assert var.max_difference(var.positions_by_name(clip), original[1]) < 1e-12
    # line by line (a renamed bone stops the fast pass) names the bad line
    with pytest.raises(AcclaimError, match="unknown bone 'LFOOT'") as err:
        parse_amc(forced.replace("lfoot", "LFOOT", 1), clip.skeleton, "s.amc")
    assert forced.splitlines()[err.value.line - 1].startswith("lfoot")
    # without the header the three values are wrong for a one-dof bone
    with pytest.raises(AcclaimError, match=r"needs \d values, found [23]"):
        parse_amc(forced.replace(":FORCE-ALL-JOINTS-BE-3DOF", ""), clip.skeleton, "n.amc")


@pytest.mark.parametrize("children", [False, True])
def test_bone_left_out_of_the_hierarchy_is_warned_and_the_rest_imported(cmu, tmp_path, original, children):
    asf, amc, begins = var.with_orphan(*var.cmu_text(cmu, "35_01"), children=children)
    write(tmp_path, "35.asf", asf)
    clip = load_clip(write(tmp_path, "35_01.amc", amc))
    skel = clip.skeleton
    names = ["extra", "extra2"] if children else ["extra"]
    assert "extra" not in skel.bone_names and sorted(skel.left_out) == names
    assert len(skel.warnings) == len(names)
    for name, line, warning in zip(names, begins, skel.warnings):
        assert asf.splitlines()[line - 1].strip() == "begin"
        assert f"35.asf:{line}:" in warning and repr(name) in warning
    assert ("only as a parent" in skel.warnings[0]) == children
    assert var.max_difference(var.positions_by_name(clip), original[1]) < 1e-12


def test_hierarchy_cycle_is_still_an_error():
    text = (":bonedata\n begin\n name a\n end\n begin\n name b\n end\n"
            ":hierarchy\n begin\n a b\n b a\n end\n")
    with pytest.raises(AcclaimError, match="cycle"):
        parse_asf(text, "c.asf")


def test_endorphin_metre_skeleton_auto_scale(cmu, tmp_path, original):
    asf, amc = var.endorphin_style(*var.cmu_text(cmu, "35_01"))
    assert "length 0.01" in asf and "order tx ty tz rx ry rz" in asf and "_dum" in asf
    write(tmp_path, "Take_001.asf", asf)
    clip = load_clip(write(tmp_path, "Take_001.amc", amc))
    skel = clip.skeleton
    declared = rest_height(skel) * skel.meters_per_unit
    assert declared > 4.0  # the CMU inch reading: a giant
    scale, reading = auto_scale(skel)
    assert scale == 1.0 and reading == "metres"
    assert clip.meters_per_unit == 1.0
    assert 1.5 < rest_height(skel) < 2.0
    names = [n for n in original[1] if n != "root"]
    assert var.max_difference(var.positions_by_name(clip), original[1], names + ["root"]) < EXACT_M
    warning = size_warning(skel, skel.meters_per_unit, "File Units")
    assert warning and f"{declared:.3g} m tall" in warning and "'File Units'" in warning and "'Auto'" in warning
    assert size_warning(skel, scale, "Auto") is None
    # the index gets the same metres as the original clip
    a, b = motion_data(clip), motion_data(original[0])
    ja = [clip.joint_names.index(n) for n in original[0].joint_names]
    assert np.abs(a.positions[:, ja] - b.positions).max() < EXACT_M


def test_tiny_or_huge_figures_without_a_fitting_unit_keep_the_declared_units(cmu):
    asf, _ = var.cmu_text(cmu, "35_01")
    skel = parse_asf(asf, "35.asf")
    for b in skel.bones:  # a figure 0.003 units tall: 0.17 mm in CMU units, 3 mm even in metres
        b.length *= 1e-4
    assert auto_scale(skel)[0] == skel.meters_per_unit
    warning = size_warning(skel, skel.meters_per_unit, "Auto")
    assert "'Auto'" in warning and "Custom" in warning


def test_find_asf_hdm05_five_actors_in_one_folder(cmu, tmp_path):
    amcs = var.hdm05_folder(cmu, tmp_path / "HDM05")
    for path, cmu_clip in amcs.items():
        actor = path.name.split("_")[1]
        assert os.path.basename(find_asf(path)) == f"HDM_{actor}.asf"  # not the decoy HDM.asf
        clip = load_clip(path)
        ref = load_clip(cmu / "asfamc" / cmu_clip.split("_")[0] / f"{cmu_clip}.amc")
        assert clip.fps == 120.0 and "_120" in clip.fps_source
        assert np.abs(clip.positions() - ref.positions()).max() < 1e-12


def test_find_asf_parent_folder_only_asf_and_the_error(cmu, tmp_path):
    amcs = var.hdm05_folder(cmu, tmp_path / "HDM05", amc_sub="amc", decoy=False)
    for path in amcs:
        assert find_asf(path) == str(tmp_path / "HDM05" / f"HDM_{path.name.split('_')[1]}.asf")
    only = tmp_path / "only"
    only.mkdir()
    write(only, "skeleton.asf", var.cmu_text(cmu, "35_01")[0])
    assert os.path.basename(find_asf(write(only, "take_12.amc", "1\n"))) == "skeleton.asf"
    assert os.path.basename(find_asf(cmu / "asfamc" / "35" / "35_01.amc")) == "35.asf"
    lone = tmp_path / "HDM05" / "amc" / "HDM_zz_01-01_01_120.amc"
    lone.write_text("1\n")
    with pytest.raises(AcclaimError) as err:
        find_asf(lone)
    reason = err.value.reason
    assert "no skeleton found" in reason and "HDM_zz_01-01_01_120" in reason
    assert str(tmp_path / "HDM05" / "amc") + ": no .asf file" in reason
    assert "5 ASFs (HDM_bd.asf, HDM_bk.asf" in reason


def test_bare_lines_of_bones_without_dof_are_read_past(cmu, original):
    asf, amc = var.cmu_text(cmu, "35_01")
    skel = read_asf(cmu / "asfamc" / "35" / "35.asf")
    with_bare = amc.replace("\nlowerback ", "\nlhipjoint\nlowerback ")
    motion = parse_amc(with_bare, skel, "b.amc")
    assert "lhipjoint" not in motion.channels
    ref = parse_amc(amc, skel, "a.amc")
    for name in ref.channels:
        assert np.array_equal(ref.channels[name], motion.channels[name])


# ---------------------------------------------------------------- the library index

def test_library_index_hdm05_folder(cmu, tmp_path):
    from motion_index.indexers.entries import entries_from_paths
    from motion_index.indexers.library.index import LibraryIndex, scan
    import motion_index_test_toy as toy
    amcs = var.hdm05_folder(cmu, tmp_path / "HDM05")
    clips, skipped = scan(tmp_path / "HDM05")
    assert not skipped and len(clips) == 5
    for c in clips:
        assert os.path.basename(c.asf) == "HDM_" + c.clip.split("_")[1] + ".asf"
    tech = toy.ToyMean()
    index = LibraryIndex(tmp_path / "HDM05", cache=tmp_path / "cache")
    report = index.update([tech], workers=1)
    assert report.clips == 5 and not report.skipped and not report.warnings
    got = {e.clip: e for e in index.entries(tech, update=False)}
    originals = [cmu / "asfamc" / c.split("_")[0] / f"{c}.amc" for c in amcs.values()]
    for path, ref in zip(amcs, entries_from_paths(tech, originals)):
        e = got[path.stem]
        assert e.frames == ref.frames and np.array_equal(e.frame_map, ref.frame_map)
        for k in ref.features:
            assert np.array_equal(e.features[k], ref.features[k])


def test_library_index_metres_rates_and_warnings(cmu, tmp_path):
    import subprocess
    import sys
    from motion_index.indexers.library.index import LibraryIndex
    import motion_index_test_toy as toy
    lib = tmp_path / "lib"
    (lib / "endorphin").mkdir(parents=True)
    (lib / "cmu").mkdir()
    (lib / "hand").mkdir()
    asf, amc = var.endorphin_style(*var.cmu_text(cmu, "35_01"))
    write(lib / "endorphin", "Take_001.asf", asf)
    write(lib / "endorphin", "Take_001.amc", amc)
    asf, amc = var.cmu_text(cmu, "35_01")
    write(lib / "cmu", "35.asf", asf)
    write(lib / "cmu", "35_01.amc", amc)
    asf, amc, begins = var.with_orphan(asf, amc)
    write(lib / "hand", "hand.asf", asf.replace(":documentation", ":documentation fps:30", 1))
    write(lib / "hand", "hand_take.amc", amc)
    tech = toy.ToyMean()
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    report = index.update([tech], workers=1)
    assert report.clips == 3 and not report.skipped
    assert len(report.warnings) == 1 and f"hand.asf:{begins[0]}: bone 'extra'" in report.warnings[0]
    assert "warning " + report.warnings[0] in report.summary()
    got = {e.clip: e for e in index.entries(tech, update=False)}
    # the metre skeleton's features are the CMU clip's (same metres), not 2.54 times larger
    ref = got["35_01"]
    order = [load_clip(lib / "endorphin" / "Take_001.amc").joint_names.index(n)
             for n in load_clip(lib / "cmu" / "35_01.amc").joint_names]
    assert np.abs(got["Take_001"].features["mean"][order] - ref.features["mean"]).max() < EXACT_M
    assert np.abs(got["Take_001"].features["height"] - ref.features["height"]).max() < EXACT_M
    # 30 frames/s from the documentation: every frame indexed (the 120 clip: every fourth)
    assert np.array_equal(got["hand_take"].frame_map, np.arange(1, got["hand_take"].frames + 1))
    assert np.array_equal(ref.frame_map, np.arange(1, ref.frames + 1, 4))
    assert index.store.clips()["hand_take"].fps == 30.0
    # a second build (all cached) still reports the warning, and so does the command line
    assert index.update([tech], workers=1).warnings == report.warnings
    index.close()
    r = subprocess.run([sys.executable, "-c", "import sys; sys.path.insert(0, sys.argv.pop(1)); import toy_technique;"
                        " toy_technique.register_toy(); from motion_index.cli import main; sys.exit(main(sys.argv[1:]))",
                        os.path.dirname(__file__), "index", "--library", str(lib), "--technique", "toy_mean",
                        "--cache", str(tmp_path / "cache")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert f"warning {lib / 'hand' / 'hand.asf'}:{begins[0]}: bone 'extra'" in r.stdout


def test_units_on_the_header_line_and_several_per_line(cmu, tmp_path, original):
    asf, amc = var.in_units(*var.cmu_text(cmu, "35_01"), "mm", 1000 * var.CMU_M)
    one_line = var.rewrite(r":units\s*\n\s*mass kg\s*\n\s*length mm\s*\n\s*angle deg", ":units mass kg length mm angle deg", asf)
    pairs = var.rewrite(r":units\s*\n\s*mass kg\s*\n\s*length mm", ":units\n  mass kg length mm", asf)
    for text in (one_line, pairs):
        write(tmp_path, "35.asf", text)
        clip = load_clip(write(tmp_path, "35_01.amc", amc))
        assert clip.skeleton.length_unit == "mm" and clip.skeleton.mass_unit == "kg"
        assert var.max_difference(var.positions_by_name(clip), original[1]) < EXACT_M
    with pytest.raises(AcclaimError, match="'angle' has no value"):
        parse_asf(":units mass kg angle\n:bonedata\n", "odd.asf")


def test_library_scan_lists_each_folder_once(cmu, tmp_path, monkeypatch):
    """Thousands of HDM05 motions in one folder: the scan must not list the folder per motion
    (2,000 AMCs took 3.7 s that way, 0.03 s listing once)."""
    from motion_index.io_amc import clip as clip_module
    from motion_index.indexers.library.index import scan
    var.hdm05_folder(cmu, tmp_path / "HDM05")
    listed = []
    real = clip_module._asfs_in
    monkeypatch.setattr(clip_module, "_asfs_in", lambda folder: listed.append(folder) or real(folder))
    clips, _ = scan(tmp_path / "HDM05")
    assert len(clips) == 5 and listed == [str(tmp_path / "HDM05")]


def _limits_in_text(asf_text):
    """{bone: [(lo, hi) in radians]} read from CMU text here (one ``(lo hi)`` a line, degrees)."""
    out, bone, inside = {}, None, False
    for line in var.lines_of(asf_text):
        t = line.replace("limits", " ").replace("(", " ").replace(")", " ").split()
        if line.split()[:1] == ["name"]:
            bone, inside = line.split()[1], False
        elif line.split()[:1] == ["limits"]:
            inside = True
        elif line.split()[:1] == ["end"]:
            inside = False
        if inside and len(t) == 2:
            out.setdefault(bone, []).append(tuple(np.radians([float(v) for v in t])))
    return out


def _limit_lines_joined(asf_text, bare=False):
    """Every bone's limits on one line (``limits (a b) (c d) (e f)``, as some writers put them), or
    with ``bare`` a ``limits`` line of its own followed by one pair a line."""
    out = []
    for line in var.lines_of(asf_text):
        s = line.strip()
        if s.startswith("(") and out and out[-1].lstrip().startswith("limits") and not bare:
            out[-1] += " " + s
        elif s.startswith("limits") and bare:
            out += ["    limits", "      " + s[len("limits"):].strip()]
        else:
            out.append(line)
    return "\n".join(out)


@pytest.mark.parametrize("bare", [False, True])
def test_limits_several_to_a_line_or_after_a_bare_limits_line(cmu, tmp_path, original, bare):
    """``limits (-160 20) (-70 70) (-60 70)`` on one line, or ``limits`` alone with the pairs on
    the lines after it: the same limits and motion as CMU's one pair a line (both were refused
    with 'a limit needs two numbers')."""
    asf, amc = var.cmu_text(cmu, "35_01")
    text = _limit_lines_joined(asf, bare)
    assert text != asf.replace("\r\n", "\n")
    write(tmp_path, "35.asf", text)
    clip = load_clip(write(tmp_path, "35_01.amc", amc))
    want = _limits_in_text(asf)
    assert len(want) == 28 and sum(map(len, want.values())) == 56
    got = {b.name: b.limits for b in clip.skeleton.bones if b.limits}
    assert got.keys() == want.keys()
    for name, pairs in want.items():
        assert np.allclose(got[name], pairs, rtol=0, atol=1e-12), name
    assert var.max_difference(var.positions_by_name(clip), original[1]) < EXACT_M


@pytest.mark.parametrize("line, reason", [("limits (-160.0 20.0) (-70.0)", "a limit needs two numbers"),
                                          ("limits (1 2) (3 4) (5 6) (7 8)", "more limits than dof")])
def test_limits_on_one_line_still_need_pairs_and_a_dof_each(line, reason):
    text = f":bonedata\n begin\n name a\n dof rx ry rz\n {line}\n end\n"
    with pytest.raises(AcclaimError, match=reason) as err:
        parse_asf(text, "lim.asf")
    assert err.value.line == 5
