"""Scene settings of the Motion Index panel (``scene.motion_index``) and its result rows.

Everything an animator sets in the panel lives here, so scripts drive the same settings:
``scene.motion_index.library_path = ...; bpy.ops.motion_index.build_index()``.
Per-technique parameters are generated from each technique's ``defaults`` (the thesis's values),
so the panel always offers exactly the parameters the technique accepts.
"""

import bpy
import numpy as np
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,
                       FloatVectorProperty, IntProperty, PointerProperty, StringProperty)
from bpy.types import PropertyGroup

from ..operators import state
from ..operators.state import PARAM_GROUPS, settings_of
from ..indexers.registry import DEFAULT_TECHNIQUE


def registered_techniques():
    """``{name: class}`` of every technique module present, in registry order (empty when none loads)."""
    try:
        from ..indexers.registry import TECHNIQUES, names
        return {n: TECHNIQUES[n] for n in names()}
    except Exception as e:  # a broken technique module must not stop the panel from registering
        print(f"Motion Index: techniques not loaded: {e}")
        return {}


def technique_items():
    """The Technique menu: every registered technique with its title and summary (the default's
    name alone when none loads, so the menu keeps a valid default)."""
    items = [(n, cls.title or n, cls.summary) for n, cls in registered_techniques().items()]
    return items or [(DEFAULT_TECHNIQUE, DEFAULT_TECHNIQUE, "")]


TECHNIQUE_ITEMS = technique_items()

BODY_PART_ITEMS = [
    ("all", "Whole body", "Every joint"),
    ("upper", "Upper body", "Torso, head and arms"),
    ("lower", "Lower body", "Root and legs"),
    ("arms", "Arms", "Both arms"),
    ("legs", "Legs", "Both legs"),
    ("left_arm", "Left arm", ""),
    ("right_arm", "Right arm", ""),
    ("left_leg", "Left leg", ""),
    ("right_leg", "Right leg", ""),
]

SPLICE_PART_ITEMS = [("all", "Whole body", "Every channel of the matched clip")] + BODY_PART_ITEMS[1:]

MODE_ITEMS = [
    ("SUBSEQUENCE", "Subsequence", "Find where the query occurs inside longer clips"),
    ("WHOLE", "Whole clip", "Compare the query with whole clips"),
]

SOURCE_ITEMS = [
    ("STRIP", "Selected strip", "The selected NLA strip of the active armature: its action and frame range"),
    ("ACTION", "Active action", "The active armature's action over its frame range (or the scene's)"),
    ("CLIP", "Library clip", "A clip of the library by id and frame range"),
]


def _redraw(context):
    screen = getattr(context, "screen", None)
    for area in (screen.areas if screen else ()):
        if area.type in {"VIEW_3D", "NLA_EDITOR"}:
            area.tag_redraw()


def _result_selected(self, context):
    """Choosing a result in the list previews it (when auto preview is on)."""
    if self.lock_updates or not self.auto_preview:
        return
    if not (0 <= self.results_index < len(self.results)):
        return
    from ..operators import preview
    try:
        preview.start_preview(context, self, self.results_index)
    except state.USER_ERRORS as e:
        print(f"Motion Index: preview: {e}")


class MotionIndexResult(PropertyGroup):
    """One ranked match, as shown in the results list and placed on the results armature's NLA."""

    rank: IntProperty(name="Rank", min=0)
    clip: StringProperty(name="Clip")
    path: StringProperty(name="File", subtype="FILE_PATH")
    score: FloatProperty(name="Score", precision=4)
    match: BoolProperty(name="Match", description="Below the technique's match threshold")
    start: IntProperty(name="Start", description="First matched frame of the clip file (1-based)")
    end: IntProperty(name="End", description="Last matched frame of the clip file (1-based)")
    description: StringProperty(name="Description", description="CMU's description of the clip")
    classes: StringProperty(name="Classes", description="Action classes from labels.tsv")
    action_name: StringProperty(name="Action", description="The imported action of this clip")
    track_name: StringProperty(name="Track", description="Its NLA track on the results armature")
    armature_name: StringProperty(name="Armature", description="The results armature holding its track")


class MotionIndexResultsArmature(PropertyGroup):
    """A BVH results armature the add-on made (a copy the user makes of one is not listed)."""

    object: PointerProperty(name="Armature", type=bpy.types.Object)


def _param_changed(self, context):
    """A technique parameter changed: the index state is that of the new parameters."""
    settings = settings_of(context)
    if settings is not None:
        _technique_changed(settings, context)


def _param_property(key, value, limits=None):
    # most defaults are the thesis's, some are later improvements: docs/techniques.md says which
    kw = dict(name=key.replace("_", " ").title(), default=value,
              description=f"Default: {value!r} (docs/techniques.md says what it does)", update=_param_changed)
    if isinstance(value, bool):
        return BoolProperty(**kw)
    # the technique's own range (its ``limits``), so the field cannot hold a value it refuses
    low, high = limits or (None, None)
    if isinstance(value, int):
        bounds = {k: int(v) for k, v in (("min", low), ("max", high)) if v is not None and abs(v) < 2 ** 31}
        return IntProperty(**kw, **bounds)
    if isinstance(value, float):
        bounds = {k: _inside_float32(v, k == "min") for k, v in (("min", low), ("max", high))
                  if v is not None and abs(v) < 1e30}
        return FloatProperty(precision=4, **kw, **bounds)
    if isinstance(value, str):
        return StringProperty(**kw)
    return None  # tuples, None, ...: left at the technique's default, not editable here


def _inside_float32(bound, up):
    """``bound`` as the nearest float32 on its inner side (a FloatProperty holds float32: 1e-6 as a
    minimum is stored as 9.99999997e-07, which the technique refuses)."""
    f = np.float32(bound)
    if (up and float(f) < bound) or (not up and float(f) > bound):
        f = np.nextafter(f, np.float32(np.inf if up else -np.inf))
    return float(f)


def technique_defaults():
    """``{name: defaults}`` of every technique module present (an empty dict when none loads)."""
    return {name: dict(cls.defaults) for name, cls in registered_techniques().items()}


def make_param_groups():
    """One PropertyGroup class per technique with a property per editable default."""
    groups = {}
    classes = registered_techniques()
    for name, defaults in technique_defaults().items():
        ann = {}
        limits = getattr(classes.get(name), "limits", {})
        for key, value in defaults.items():
            if key == "mode" and value in ("subsequence", "whole"):
                continue  # the panel's Mode (whole clip / subsequence) sets it
            if key.isidentifier() and not key.startswith("_"):
                prop = _param_property(key, value, limits.get(key))
                if prop is not None:
                    ann[key] = prop
        cls = type(f"MOTIONINDEX_PG_params_{name}", (PropertyGroup,), {"__annotations__": ann,
                                                                      "technique": name})
        groups[name] = cls
    return groups


def _technique_changed(self, context):
    from ..operators import build_index
    build_index.refresh_state(context.scene, self)
    _redraw(context)


def _library_changed(self, context):
    _technique_changed(self, context)


class MotionIndexSettings(PropertyGroup):
    """``scene.motion_index``: library, technique, search options, results and index state."""

    library_path: StringProperty(name="Library", subtype="DIR_PATH", update=_library_changed,
                                 description="Folder of ASF/AMC and BVH clips (searched recursively)")
    cache_path: StringProperty(name="Cache", subtype="DIR_PATH",
                               description="Where index caches are stored (empty: the extension's "
                                           "user folder, or a user cache folder)")
    technique: EnumProperty(name="Technique", items=TECHNIQUE_ITEMS, default=DEFAULT_TECHNIQUE,
                            update=_technique_changed)
    top_k: IntProperty(name="Results", default=10, min=1, max=200,
                       description="How many results to list and place on the NLA")
    body_part: EnumProperty(name="Body part", items=BODY_PART_ITEMS, default="all",
                            description="Compare only these joints")
    mode: EnumProperty(name="Mode", items=MODE_ITEMS, default="SUBSEQUENCE", update=_technique_changed)
    include_self: BoolProperty(name="Include query clip", default=False,
                               description="Keep the query's own library clip in the results")

    query_source: EnumProperty(name="Query", items=SOURCE_ITEMS, default="STRIP")
    query_clip: StringProperty(name="Clip", description="Library clip id, e.g. 35_01")
    query_start: IntProperty(name="Start", default=1, min=1, description="First frame (1-based, of the file)")
    query_end: IntProperty(name="End", default=0, min=0, description="Last frame (0: to the end)")

    # results
    results: CollectionProperty(type=MotionIndexResult)
    results_index: IntProperty(name="Result", default=-1, update=_result_selected)
    results_object: PointerProperty(name="Results armature", type=bpy.types.Object)
    # the results armatures of BVH skeletons: with results_object, the only armatures whose tracks a
    # search clears and Clear Results deletes (a copy the user makes keeps their mark, not this)
    bvh_results_objects: CollectionProperty(type=MotionIndexResultsArmature, options={"HIDDEN"})
    results_query: StringProperty(name="Query", description="What the listed results were found for")
    results_technique: StringProperty()
    results_higher_is_better: BoolProperty(default=False)
    query_root: FloatVectorProperty(name="Query root", size=3, description="Query root at its first frame (world)")
    query_heading: FloatProperty(name="Query heading", subtype="ANGLE")
    query_has_root: BoolProperty(default=False, description="The query came from an armature (its root is known)")
    query_frame: IntProperty(name="Query frame", default=1, description="Scene frame where the query starts")
    results_note: StringProperty(default="", description="How the last search went")
    auto_preview: BoolProperty(name="Preview on select", default=True,
                               description="Choosing a result in the list previews it")
    align_preview: BoolProperty(name="Align to query", default=True,
                                description="Move the results armature to the query's root position and heading "
                                            "while previewing")
    lock_updates: BoolProperty(default=False, options={"HIDDEN", "SKIP_SAVE"})
    preview_state: StringProperty(default="", options={"HIDDEN"},
                                  description="What the preview changed (JSON), to put back on stop")
    preview_object: PointerProperty(type=bpy.types.Object, options={"HIDDEN"},
                                    description="The armature the running preview moved (a copy of it is the user's)")
    preview_others: CollectionProperty(type=MotionIndexResultsArmature, options={"HIDDEN"},
                                       description="The other armatures the running preview moved, in its state's order")

    # splice
    splice_target: PointerProperty(name="Target", type=bpy.types.Object,
                                   poll=lambda self, ob: ob.type == "ARMATURE",
                                   description="Armature to splice onto (empty: the active armature)")
    splice_part: EnumProperty(name="Channels", items=SPLICE_PART_ITEMS, default="all",
                              description="Splice only this body part's channels")
    blend_type: EnumProperty(name="Blend", items=[("REPLACE", "Replace", ""), ("COMBINE", "Combine", "")],
                             default="REPLACE")
    blend_in: FloatProperty(name="Blend in", default=6.0, min=0.0)
    blend_out: FloatProperty(name="Blend out", default=6.0, min=0.0)
    align_root: BoolProperty(name="Align root", default=True,
                             description="Move and turn the spliced root to where the previous strip ends")

    # index state (updated by Build Index and when the library or technique changes)
    index_clips: IntProperty(name="Clips", default=0)
    index_frames: IntProperty(name="Frames", default=0)
    index_built: StringProperty(name="Built", default="")
    index_changed: IntProperty(name="Changed", default=0, description="Clips changed since the index was built")
    index_skipped: IntProperty(name="Skipped", default=0)
    index_message: StringProperty(name="Last build", default="")
    is_building: BoolProperty(default=False, options={"SKIP_SAVE"})
    build_progress: FloatProperty(default=0.0, min=0.0, max=1.0, subtype="FACTOR", options={"SKIP_SAVE"})
    build_status: StringProperty(default="", options={"SKIP_SAVE"})


def classes():
    return [MotionIndexResult, MotionIndexResultsArmature] + list(PARAM_GROUPS.values()) + [MotionIndexSettings]


def register():
    PARAM_GROUPS.clear()
    PARAM_GROUPS.update(make_param_groups())
    for name, cls in PARAM_GROUPS.items():
        MotionIndexSettings.__annotations__["params_" + name] = PointerProperty(type=cls)
    for cls in classes():
        bpy.utils.register_class(cls)
    bpy.types.Scene.motion_index = PointerProperty(type=MotionIndexSettings)


def unregister():
    if hasattr(bpy.types.Scene, "motion_index"):
        del bpy.types.Scene.motion_index
    for cls in reversed(classes()):
        if getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)
    for key in [k for k in MotionIndexSettings.__annotations__ if k.startswith("params_")]:
        del MotionIndexSettings.__annotations__[key]
    PARAM_GROUPS.clear()
