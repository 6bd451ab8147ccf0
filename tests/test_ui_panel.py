"""The panel code as far as headless allows: registering twice, property updates, the results
list's filter and sort functions on fake rows, the panels' draw code on a recording layout
(every property and operator it names must exist), operator polls, the background build thread
with its cancel, and the ``motion_index`` command line command."""

import io
import json
import os
import shutil
import contextlib
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

pytestmark = pytest.mark.blender


@pytest.fixture(scope="module")
def small_library(cmu, tmp_path_factory):
    """Copies of three real clips (copies, so the test can modify them)."""
    root = tmp_path_factory.mktemp("panel_library")
    for subject, clips in (("35", ("35_01", "35_02")), ("60", ("60_01",))):
        folder = root / subject
        folder.mkdir()
        shutil.copy(cmu / "asfamc" / subject / f"{subject}.asf", folder)
        for clip in clips:
            shutil.copy(cmu / "asfamc" / subject / f"{clip}.amc", folder)
    return root


def fresh(library, cache):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    settings = bpy.context.scene.motion_index
    settings.library_path = str(library)
    settings.cache_path = str(cache)
    settings.technique = "features"
    return settings


# ---------------------------------------------------------------- registration

PANEL_IDS = [f"MOTIONINDEX_PT_{space}_{part}" for space in ("view_3d", "nla_editor")
             for part in ("library", "search", "splice")]
OPERATORS = ["build_index", "cancel_build", "refresh_index", "search", "preview", "stop_preview", "splice",
             "clear_results", "import_result"]


def _registered_state():
    return (hasattr(bpy.types.Scene, "motion_index"),
            all(hasattr(bpy.types, p) for p in PANEL_IDS),
            hasattr(bpy.types, "MOTIONINDEX_UL_results"),
            all(hasattr(bpy.types, f"MOTION_INDEX_OT_{op}") for op in OPERATORS))


def test_register_unregister_twice(registered):
    assert _registered_state() == (True, True, True, True)
    for _ in range(2):
        registered.unregister()
        assert _registered_state() == (False, False, False, False)
        registered.register()
        assert _registered_state() == (True, True, True, True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    settings = bpy.context.scene.motion_index
    # per-technique parameters come from each technique's defaults (the thesis's values)
    from motion_index.indexers import TECHNIQUES, technique
    for name in ("features", "dtw_3d", "pca_svd"):
        group = getattr(settings, "params_" + name)
        for key, value in TECHNIQUES[name].defaults.items():
            if isinstance(value, (bool, int, float, str)) and value not in ("subsequence", "whole"):
                assert getattr(group, key) == pytest.approx(value) if isinstance(value, float) else \
                    getattr(group, key) == value, (name, key)
    # a number field holds only what its technique accepts: its range is the technique's limits
    for name in ("pca_svd", "ppca", "features", "dtw_quat", "dtw_3d", "fusion"):
        group, cls = getattr(settings, "params_" + name), TECHNIQUES[name]
        assert cls.limits or name == "features"
        for key, (low, high) in cls.limits.items():
            prop = group.bl_rna.properties.get(key)
            if prop is None or prop.type not in ("INT", "FLOAT"):
                continue
            assert prop.hard_min == pytest.approx(low), (name, key)
            if high < 1e30:
                assert prop.hard_max == pytest.approx(high), (name, key)
            for edge in (prop.hard_min, prop.hard_max):   # what the field stores at its ends is accepted
                setattr(group, key, edge)
                technique(name, **{key: getattr(group, key)})


# ---------------------------------------------------------------- properties and state

def test_property_updates_and_index_state(registered, small_library, tmp_path):
    settings = fresh(small_library, tmp_path / "cache")
    assert settings.index_clips == 0 and not settings.index_built
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    assert (settings.index_clips, settings.index_frames, settings.index_changed) == (3, 358 + 406 + 2242, 0)
    # switching technique updates the state: no dtw_3d index yet
    settings.technique = "dtw_3d"
    assert settings.index_clips == 0
    settings.technique = "features"
    assert settings.index_clips == 3 and settings.index_built
    # so does a parameter that changes the stored features
    settings.params_features.feature_set = "mueller39"
    assert settings.index_clips == 0
    settings.params_features.feature_set = "thesis19"
    assert settings.index_clips == 3
    # a changed file and a new file count as changed since the build
    amc = small_library / "35" / "35_02.amc"
    amc.write_bytes(amc.read_bytes() + b"\n")
    shutil.copy(small_library / "35" / "35_01.amc", small_library / "35" / "35_99.amc")
    assert bpy.ops.motion_index.refresh_index() == {"FINISHED"}
    assert settings.index_changed == 2
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    assert (settings.index_clips, settings.index_changed) == (4, 0)
    # a library folder that does not exist shows in the state, without raising from the update
    settings.library_path = str(tmp_path / "gone")
    assert settings.index_clips == 0 and "not found" in settings.build_status
    (small_library / "35" / "35_99.amc").unlink()


def test_fusion_is_built_from_its_members(registered, small_library, tmp_path):
    """fusion counts as indexed once its members are, and its results list sorts high first."""
    settings = fresh(small_library, tmp_path / "cache")
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}  # features only
    settings.technique = "fusion"
    assert settings.index_clips == 0  # dtw_quat and dtw_3d are missing
    settings.technique = "dtw_quat"
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    settings.technique = "fusion"
    assert settings.index_clips == 0
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}  # builds what is missing: dtw_3d
    settings.technique = "dtw_3d"
    assert settings.index_clips == 3
    settings.technique = "fusion"
    assert settings.index_clips == 3 and settings.index_built
    settings.query_source, settings.query_clip, settings.query_start, settings.query_end = "CLIP", "35_01", 1, 240
    settings.top_k = 2
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    assert [r.clip for r in settings.results] == ["35_02", "60_01"]  # the other walk first
    assert settings.results_higher_is_better and settings.results_technique == "fusion"
    assert settings.results[0].score > settings.results[1].score


# ---------------------------------------------------------------- the results list

def rows():
    def row(rank, clip, score, match, description="", classes=""):
        return SimpleNamespace(rank=rank, clip=clip, score=score, match=match, description=description,
                               classes=classes)
    return [row(1, "35_04", 0.10, True, "walk", "walk"),
            row(2, "60_01", 0.40, False, "salsa", "dance_salsa"),
            row(3, "02_01", 0.20, True, "walk", "walk"),
            row(4, "49_08", 0.90, False, "cartwheel", "cartwheel")]


def test_filter_flags():
    from motion_index.ui.results_list import filter_flags
    items = rows()
    assert filter_flags(items) == [1, 1, 1, 1]
    assert filter_flags(items, "35") == [1, 0, 0, 0]
    assert filter_flags(items, "WALK", bitflag=8) == [8, 0, 8, 0]  # description/classes, any case
    assert filter_flags(items, "walk", invert=True) == [0, 1, 0, 1]
    assert filter_flags(items, matches_only=True) == [1, 0, 1, 0]
    assert filter_flags(items, "salsa", matches_only=True) == [0, 0, 0, 0]
    assert filter_flags(items, "*_0?") == [1, 1, 1, 1] and filter_flags(items, "0?_*") == [0, 0, 1, 0]


def _apply(order, items):
    """Rows in displayed order from Blender's flt_neworder (new position of each row)."""
    shown = [None] * len(items)
    for i, pos in enumerate(order):
        shown[pos] = items[i].clip
    return shown


def test_sort_order():
    from motion_index.ui.results_list import sort_order
    items = rows()
    assert _apply(sort_order(items, "SCORE"), items) == ["35_04", "02_01", "60_01", "49_08"]
    assert _apply(sort_order(items, "SCORE", reverse=True), items) == ["49_08", "60_01", "02_01", "35_04"]
    assert _apply(sort_order(items, "SCORE", higher_is_better=True), items) == ["49_08", "60_01", "02_01", "35_04"]
    assert _apply(sort_order(items, "NAME"), items) == ["02_01", "35_04", "49_08", "60_01"]
    assert _apply(sort_order(items, "RANK"), items) == ["35_04", "60_01", "02_01", "49_08"]
    assert sort_order([], "SCORE") == []


def test_uilist_filter_items_with_fake_list():
    from motion_index.ui.results_list import MOTIONINDEX_UL_results
    fake = SimpleNamespace(filter_name="walk", matches_only=False, invert_filter=False, reverse_order=False,
                           sort_key="NAME", bitflag_filter_item=1 << 30)
    data = SimpleNamespace(results=rows(), results_higher_is_better=False)
    flags, order = MOTIONINDEX_UL_results.filter_items(fake, None, data, "results")
    assert flags == [1 << 30, 0, 1 << 30, 0]
    assert _apply(order, data.results) == ["02_01", "35_04", "49_08", "60_01"]


# ---------------------------------------------------------------- drawing

def test_uilist_draw_item():
    from motion_index.ui.results_list import MOTIONINDEX_UL_results
    item = SimpleNamespace(clip="35_04", score=0.0123, match=True, start=73, end=433, description="walk",
                           classes="walk")
    for layout_type, expected in (("DEFAULT", ["35_04", "0.0123", "73-433", "walk"]),
                                  ("COMPACT", ["35_04", "0.0123", "73-433"]), ("GRID", ["35_04"])):
        log = []
        fake = SimpleNamespace(layout_type=layout_type)
        MOTIONINDEX_UL_results.draw_item(fake, None, RecordingLayout(log), None, item, 0, None, "results_index")
        assert [e[1] for e in log if e[0] == "label"] == expected
    item.start = item.end = 0
    log = []
    MOTIONINDEX_UL_results.draw_item(SimpleNamespace(layout_type="COMPACT"), None, RecordingLayout(log), None,
                                     item, 0, None, "results_index")
    assert ("label", "whole clip") in log


class RecordingLayout:
    """Stands in for UILayout: records calls and checks that named properties and operators exist."""

    def __init__(self, log):
        self.log = log
        self.use_property_split = self.use_property_decorate = False
        self.scale_x = 1.0
        self.alignment = "EXPAND"

    def _child(self, *args, **kw):
        return RecordingLayout(self.log)

    row = column = box = split = _child

    def label(self, text="", icon="NONE", **kw):
        self.log.append(("label", text))

    def prop(self, data, name, **kw):
        assert name in data.bl_rna.properties, f"{type(data).__name__} has no property {name}"
        self.log.append(("prop", name))

    def operator(self, idname, **kw):
        cat, name = idname.split(".")
        assert hasattr(getattr(bpy.types, f"{cat.upper()}_OT_{name}", None), "bl_idname"), idname
        self.log.append(("operator", idname))
        return SimpleNamespace()

    def progress(self, factor=0.0, text="", **kw):
        assert 0.0 <= factor <= 1.0
        self.log.append(("progress", factor, text))

    def template_list(self, list_type, list_id, data, prop, active_data, active_prop, **kw):
        assert hasattr(bpy.types, list_type)
        assert prop in data.bl_rna.properties and active_prop in active_data.bl_rna.properties
        self.log.append(("template_list", prop))


def _draw_all(context):
    from motion_index.ui import panels
    log = []
    for draw in (panels.draw_library, panels.draw_search, panels.draw_splice):
        draw(RecordingLayout(log), context)
    return log


def test_panels_draw(registered, small_library, tmp_path, monkeypatch):
    from motion_index.operators import build_index
    settings = fresh(small_library, tmp_path / "cache")
    assert hasattr(bpy.types.UILayout.bl_rna.functions, "get") and "progress" in bpy.types.UILayout.bl_rna.functions
    log = _draw_all(bpy.context)
    names = [entry[1] for entry in log if entry[0] in ("prop", "operator")]
    for expected in ("library_path", "technique", "motion_index.build_index", "motion_index.search",
                     "top_k", "body_part", "mode", "motion_index.preview", "motion_index.stop_preview",
                     "motion_index.splice", "splice_part", "blend_type", "blend_in", "blend_out", "align_root"):
        assert expected in names, expected
    # the chosen technique's own parameters are drawn
    assert "feature_set" in names and "hysteresis" in names
    assert ("template_list", "results") in log
    assert ("label", "No index yet") in log
    # while building: a progress bar and Cancel instead of Build
    settings.is_building, settings.build_progress, settings.build_status = True, 0.25, "1/4 35_01"
    monkeypatch.setattr(build_index, "_JOB", SimpleNamespace(thread=SimpleNamespace(is_alive=lambda: True)))
    log = _draw_all(bpy.context)
    assert ("progress", 0.25, "1/4 35_01") in log
    assert ("operator", "motion_index.cancel_build") in log and ("operator", "motion_index.build_index") not in log
    monkeypatch.setattr(build_index, "_JOB", None)
    settings.is_building = False
    settings.technique = "dtw_3d"
    assert "rho" in [e[1] for e in _draw_all(bpy.context) if e[0] == "prop"]
    # a results row is described under the list
    item = settings.results.add()
    item.clip, item.description, item.start, item.end = "35_04", "walk", 10, 300
    settings.lock_updates = True
    settings.results_index = 0
    settings.lock_updates = False
    assert ("label", "35_04: walk") in _draw_all(bpy.context)


def test_panel_classes_target_both_editors(registered):
    from motion_index.ui import panels
    spaces = {(cls.bl_space_type, cls.bl_region_type, cls.bl_category) for cls in panels.PANELS}
    assert spaces == {("VIEW_3D", "UI", "Motion Index"), ("NLA_EDITOR", "UI", "Motion Index")}


# ---------------------------------------------------------------- polls

def test_operator_polls(registered, small_library, tmp_path, amc_path):
    settings = fresh(small_library, tmp_path / "cache")
    ops = bpy.ops.motion_index
    assert ops.build_index.poll() and ops.refresh_index.poll()
    assert not ops.cancel_build.poll()
    assert not any(op.poll() for op in (ops.preview, ops.stop_preview, ops.splice, ops.import_result,
                                        ops.clear_results))
    assert not ops.search.poll()  # no active armature
    settings.query_source = "CLIP"
    assert ops.search.poll()
    settings.library_path = ""
    assert not ops.build_index.poll()


# ---------------------------------------------------------------- the build thread

def test_build_in_worker_thread_and_cancel(registered, cmu, tmp_path):
    from motion_index.operators import build_index
    settings = fresh(cmu / "asfamc", tmp_path / "cache")
    assert bpy.ops.motion_index.build_index(threaded=True, workers=1) == {"FINISHED"}
    assert build_index.is_building() and settings.is_building
    assert bpy.ops.motion_index.cancel_build.poll() and not bpy.ops.motion_index.build_index.poll()
    assert not bpy.ops.motion_index.search.poll()
    # let a few clips finish (the timer function drains the queue, as Blender's timer would)
    import time
    end = time.monotonic() + 60
    while settings.build_progress == 0.0 and time.monotonic() < end:
        build_index._poll_job()
        time.sleep(0.05)
    assert settings.build_progress > 0.0 and "/" in settings.build_status
    assert bpy.ops.motion_index.cancel_build() == {"FINISHED"}
    assert build_index.wait_for_build(timeout=120)
    assert not settings.is_building and "cancelled" in settings.index_message
    assert 0 < settings.index_clips < 95  # the clips done before the cancel are kept
    assert not bpy.app.timers.is_registered(build_index._poll_job)


def test_a_build_outlives_opening_a_file_saved_while_it_ran(registered, small_library, tmp_path):
    """Saved during a background build and opened again: the timer still applies the build's end
    (a file load removed it: the progress never ended) and the panel offers Build Index (it
    showed the saved 'building' state with a Cancel Build that could not run, until the next build)."""
    from motion_index.operators import build_index
    settings = fresh(small_library, tmp_path / "cache")
    assert bpy.ops.motion_index.build_index(threaded=True, workers=1) == {"FINISHED"}
    path = str(tmp_path / "during.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    assert bpy.app.timers.is_registered(build_index._poll_job)
    assert build_index.wait_for_build(timeout=300)
    settings = bpy.context.scene.motion_index
    assert settings.index_clips == 3 and not settings.is_building
    bpy.ops.wm.open_mainfile(filepath=path)   # the file still says a build runs; none does
    assert bpy.context.scene.motion_index.is_building
    log = _draw_all(bpy.context)
    assert ("operator", "motion_index.build_index") in log and ("operator", "motion_index.cancel_build") not in log
    assert not [e for e in log if e[0] == "progress"]


def test_a_build_in_the_worker_thread_prepares_the_searches(registered, small_library, tmp_path):
    """With dtw_3d the build goes on to compute every clip's two-way values and stores them, so
    the first Find Similar computes none (its search finds them all known)."""
    from motion_index.operators import build_index
    settings = fresh(small_library, tmp_path / "cache")
    settings.technique = "dtw_3d"
    assert bpy.ops.motion_index.build_index(threaded=True, workers=1) == {"FINISHED"}
    bpy.context.scene.name = "Shot 010"    # renamed while it builds: the build still finds its scene
    assert build_index.wait_for_build(timeout=300)
    assert not settings.is_building and settings.build_progress == 1.0
    n = settings.index_clips
    assert n >= 3 and f"search values of {n} clip(s) prepared" in settings.index_message, settings.index_message
    assert len(list((tmp_path / "cache").rglob("search_state/two_way-*.npz"))) == 1
    index = build_index.open_index(settings)
    tech = build_index.make_technique(settings)
    state = index.prepare(tech, index.entries(tech, update=False)).state.two_way
    assert np.isfinite(state.mu).all() and np.isfinite(state.hub).all()


# ---------------------------------------------------------------- command line

def test_cli_command(registered, small_library, tmp_path):
    from motion_index.operators import cli_command
    if hasattr(bpy.utils, "register_cli_command"):
        assert cli_command._handle is not None
    cache = str(tmp_path / "cli cache")
    assert cli_command.run(["index", "--library", str(small_library), "--technique", "features",
                            "--cache", cache, "--workers", "1"]) == 0
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = cli_command.run(["search", "--library", str(small_library), "--technique", "features",
                                "--cache", cache, "--query", "35_01:1-200", "--top", "3", "--json"])
    assert code == 0
    text = out.getvalue()
    found = json.loads(text[text.index("{") if text.lstrip().startswith("{") else text.index("["):])
    clips = [m["clip"] for m in (found["matches"] if isinstance(found, dict) else found)]
    assert set(clips) <= {"35_01", "35_02", "60_01"} and clips
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert cli_command.run(["no-such-command"]) != 0
        assert cli_command.run(["--help"]) == 0


def test_cache_folder_choice(registered, monkeypatch, tmp_path):
    """Installed as an extension the cache goes to the extension's user folder; the panel's Cache
    setting and $MOTION_INDEX_CACHE come first; otherwise the library index's default."""
    from motion_index.indexers.library.index import default_cache_dir
    from motion_index.operators import build_index
    settings = fresh(tmp_path, "")
    calls = []

    def fake_user_path(package, path="", create=False):
        calls.append((package, path, create))
        return str(tmp_path / "ext" / path)
    monkeypatch.setattr(bpy.utils, "extension_path_user", fake_user_path)
    monkeypatch.delenv("MOTION_INDEX_CACHE", raising=False)
    monkeypatch.setattr(build_index, "__package__", "motion_index.operators")
    assert build_index.cache_dir(settings, str(tmp_path)) == default_cache_dir(str(tmp_path)) and not calls
    monkeypatch.setattr(build_index, "__package__", "bl_ext.user_default.motion_index.operators")
    folder = build_index.cache_dir(settings, str(tmp_path))
    assert calls == [("bl_ext.user_default.motion_index", "cache", True)]
    assert folder == os.path.join(str(tmp_path / "ext" / "cache"), os.path.basename(default_cache_dir(str(tmp_path))))
    monkeypatch.setenv("MOTION_INDEX_CACHE", str(tmp_path / "env"))
    assert build_index.cache_dir(settings, str(tmp_path)).startswith(str(tmp_path / "env"))
    settings.cache_path = str(tmp_path / "mine")
    assert build_index.cache_dir(settings, str(tmp_path)).startswith(str(tmp_path / "mine"))


def test_every_operator_that_changes_the_scene_can_be_undone(registered):
    for name in ("import_anim.asf_amc", "motion_index.search", "motion_index.splice", "motion_index.preview",
                 "motion_index.stop_preview", "motion_index.import_result", "motion_index.clear_results"):
        group, op = name.split(".")
        rna = getattr(getattr(bpy.ops, group), op).get_rna_type()
        cls = bpy.types.Operator.bl_rna_get_subclass_py(rna.identifier)
        assert "UNDO" in cls.bl_options, name


def test_undo_after_a_build_shows_the_index_that_is_there(registered, small_library, tmp_path):
    """Build Index writes the index on disk and is no undo step; an undo to a step taken before the
    build (here: undoing a setting changed after it) shows the index that is on disk, and redo too
    (before: 'No index yet' and no build line, the panel as before the build)."""
    settings = fresh(small_library, tmp_path / "cache")
    clips = len(list(small_library.rglob("*.amc")))
    assert settings.index_clips == 0 and not settings.index_message
    bpy.ops.ed.undo_push(message="before the build")
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    built = (settings.index_clips, settings.index_frames, settings.index_built, settings.index_message)
    assert built[0] == clips and built[1] > 0 and built[3]
    settings.top_k = 7  # what the user does next: its own undo step, taken after the build
    bpy.ops.ed.undo_push(message="top_k")
    assert bpy.ops.ed.undo() == {"FINISHED"}
    settings = bpy.context.scene.motion_index
    assert settings.top_k == 10   # undone
    assert (settings.index_clips, settings.index_frames, settings.index_built, settings.index_message) == built
    assert not settings.is_building
    assert bpy.ops.ed.redo() == {"FINISHED"}
    settings = bpy.context.scene.motion_index
    assert settings.top_k == 7 and settings.index_clips == clips
