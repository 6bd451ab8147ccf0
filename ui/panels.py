"""The "Motion Index" tab in the 3D Viewport and NLA editor sidebars.

Three panels per editor: Library (folder, technique and its parameters, Build Index, index state
and progress), Search (query, options, Find Similar, the results list, preview) and Splice.
The same draw functions serve both editors.
"""

import bpy

from ..operators import state
from ..operators.state import settings_of as _settings

CATEGORY = "Motion Index"


def draw_progress(layout, factor, text):
    """A progress bar (UILayout.progress, Blender 4.0+), else a label with the percentage."""
    if hasattr(layout, "progress"):
        layout.progress(factor=factor, text=text)
    else:
        layout.label(text=f"{text} ({100 * factor:.0f}%)")


def draw_library(layout, context):
    from ..operators import build_index
    settings = _settings(context)
    if settings is None:
        layout.label(text="Motion Index is not registered", icon="ERROR")
        return
    layout.use_property_split = True
    layout.use_property_decorate = False
    layout.prop(settings, "library_path")
    layout.prop(settings, "technique")
    keys = state.param_keys(settings.technique)
    group = getattr(settings, "params_" + settings.technique, None)
    if keys and group is not None:
        box = layout.box()
        box.label(text="Parameters")
        for key in keys:
            box.prop(group, key)
    elif not keys:
        layout.label(text=f"{settings.technique}: technique not available", icon="ERROR")
    building = build_index.job_running()
    if building:
        draw_progress(layout, settings.build_progress, settings.build_status or "Building")
        layout.operator("motion_index.cancel_build", icon="CANCEL")
    else:
        row = layout.row(align=True)
        row.operator("motion_index.build_index", icon="FILE_REFRESH")
        row.operator("motion_index.refresh_index", text="", icon="RECOVER_LAST")
    col = layout.column(align=True)
    col.use_property_split = False
    if settings.index_clips:
        col.label(text=f"{settings.index_clips} clips, {settings.index_frames} frames", icon="CHECKMARK")
        col.label(text=f"Built {settings.index_built}")
        if settings.index_changed:
            col.label(text=f"{settings.index_changed} clip(s) changed since: build again", icon="INFO")
    else:
        col.label(text="No index yet", icon="INFO")
    if settings.index_message:
        col.label(text=settings.index_message)
    if settings.build_status and not building:
        col.label(text=settings.build_status, icon="ERROR")


def draw_search(layout, context):
    settings = _settings(context)
    if settings is None:
        return
    col = layout.column()
    col.use_property_split = True
    col.use_property_decorate = False
    col.prop(settings, "query_source")
    if settings.query_source == "CLIP":
        col.prop(settings, "query_clip")
        row = col.row(align=True)
        row.prop(settings, "query_start")
        row.prop(settings, "query_end")
    col.prop(settings, "mode")
    col.prop(settings, "body_part")
    col.prop(settings, "top_k")
    col.prop(settings, "include_self")
    layout.operator("motion_index.search", icon="VIEWZOOM")
    if settings.results_query:
        layout.label(text=f"Results for {settings.results_query}")
    layout.template_list("MOTIONINDEX_UL_results", "", settings, "results", settings, "results_index", rows=5)
    if 0 <= settings.results_index < len(settings.results):
        item = settings.results[settings.results_index]
        box = layout.box()
        box.label(text=f"{item.clip}: {item.description or 'no description'}")
        box.label(text=f"Score {item.score:.4g}, {'match' if item.match else 'no match'}, "
                       f"frames {item.start}-{item.end}" + (f", {item.classes}" if item.classes else ""))
    row = layout.row(align=True)
    row.prop(settings, "auto_preview", text="On select")
    row.prop(settings, "align_preview", text="Align")
    row = layout.row(align=True)
    row.operator("motion_index.preview", icon="PLAY")
    row.operator("motion_index.stop_preview", icon="PAUSE")
    row = layout.row(align=True)
    row.operator("motion_index.import_result", icon="IMPORT")
    row.operator("motion_index.clear_results", icon="TRASH")


def draw_splice(layout, context):
    settings = _settings(context)
    if settings is None:
        return
    col = layout.column()
    col.use_property_split = True
    col.use_property_decorate = False
    col.prop(settings, "splice_target")
    col.prop(settings, "splice_part")
    col.prop(settings, "blend_type")
    row = col.row(align=True)
    row.prop(settings, "blend_in")
    row.prop(settings, "blend_out")
    col.prop(settings, "align_root")
    layout.operator("motion_index.splice", icon="NLA_PUSHDOWN")


def _panel(space, suffix, label, draw_fn, parent=None, closed=False):
    attrs = {
        "bl_idname": f"MOTIONINDEX_PT_{space.lower()}_{suffix}",
        "bl_label": label,
        "bl_space_type": space,
        "bl_region_type": "UI",
        "bl_category": CATEGORY,
        "draw": lambda self, context: draw_fn(self.layout, context),
    }
    if parent:
        attrs["bl_parent_id"] = parent
    if closed:
        attrs["bl_options"] = {"DEFAULT_CLOSED"}
    return type(attrs["bl_idname"], (bpy.types.Panel,), attrs)


def make_panels():
    panels = []
    for space in ("VIEW_3D", "NLA_EDITOR"):
        panels.append(_panel(space, "library", "Library", draw_library))
        panels.append(_panel(space, "search", "Find Similar", draw_search))
        panels.append(_panel(space, "splice", "Splice", draw_splice))
    return tuple(panels)


PANELS = make_panels()


def register():
    for cls in PANELS:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(PANELS):
        if getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)
