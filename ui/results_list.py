"""The results list: one row per match (clip, score, match yes/no, matched frames, description).

Filtering (by name, matches only) and sorting (by score or name) are plain functions over rows,
so they are tested without a window; ``filter_items`` only wires them to Blender's list.
"""

import bpy
from bpy.props import BoolProperty, EnumProperty
from bpy.types import UIList


def _fields(item):
    return (item.clip.lower(), item.description.lower(), item.classes.lower())


def filter_flags(items, name_filter="", matches_only=False, invert=False, bitflag=1):
    """A flag per row: ``bitflag`` where the row is shown. ``name_filter`` matches the clip id,
    description or classes (case-insensitive, ``*`` wildcards allowed); ``invert`` flips it."""
    import fnmatch
    pattern = (name_filter or "").strip().lower()
    if pattern and not any(c in pattern for c in "*?["):
        pattern = f"*{pattern}*"
    flags = []
    for item in items:
        shown = True
        if pattern:
            shown = any(fnmatch.fnmatchcase(text, pattern) for text in _fields(item))
            if invert:
                shown = not shown
        if matches_only and not item.match:
            shown = False
        flags.append(bitflag if shown else 0)
    return flags


def sort_order(items, key="SCORE", reverse=False, higher_is_better=False):
    """Blender's ``flt_neworder``: for each row, its new position. ``SCORE`` puts the best first
    (lowest distance, or highest similarity when ``higher_is_better``); ``NAME`` sorts by clip id."""
    n = len(items)
    if key == "NAME":
        ranked = sorted(range(n), key=lambda i: (items[i].clip.lower(), i))
    elif key == "SCORE":
        sign = -1.0 if higher_is_better else 1.0
        ranked = sorted(range(n), key=lambda i: (sign * items[i].score, i))
    else:  # RANK: the order the technique returned
        ranked = sorted(range(n), key=lambda i: (items[i].rank, i))
    if reverse:
        ranked.reverse()
    order = [0] * n
    for position, i in enumerate(ranked):
        order[i] = position
    return order


def frames_text(item):
    if item.start <= 0 or item.end <= 0:
        return "whole clip"
    return f"{item.start}-{item.end}"


class MOTIONINDEX_UL_results(UIList):
    """Ranked results of the last search."""

    bl_idname = "MOTIONINDEX_UL_results"

    matches_only: BoolProperty(name="Matches only", default=False,
                               description="Show only results below the match threshold")
    sort_key: EnumProperty(name="Sort", items=[("SCORE", "Score", "Best first"), ("NAME", "Name", "By clip id"),
                                               ("RANK", "Rank", "As returned")], default="SCORE")
    # own flags rather than the built-in use_filter_invert/use_filter_sort_reverse, whose meaning
    # with a custom filter_items is left to the list itself
    invert_filter: BoolProperty(name="Invert", default=False, description="Show rows NOT matching the name")
    reverse_order: BoolProperty(name="Reverse", default=False, description="Reverse the sort order")

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        if self.layout_type in {"DEFAULT", "COMPACT"}:
            row = layout.row(align=True)
            row.label(text=item.clip, icon="CHECKMARK" if item.match else "BLANK1")
            row.label(text=f"{item.score:.3g}")
            row.label(text=frames_text(item))
            if self.layout_type == "DEFAULT":
                sub = row.row()
                sub.scale_x = 1.6
                sub.label(text=item.description or item.classes)
        else:
            layout.alignment = "CENTER"
            layout.label(text=item.clip)

    def draw_filter(self, context, layout):
        row = layout.row(align=True)
        row.prop(self, "filter_name", text="")
        row.prop(self, "invert_filter", text="", icon="ARROW_LEFTRIGHT")
        row = layout.row(align=True)
        row.prop(self, "matches_only")
        row.prop(self, "sort_key", text="")
        row.prop(self, "reverse_order", text="", icon="SORT_DESC")

    def filter_items(self, context, data, propname):
        items = getattr(data, propname)
        flags = filter_flags(items, self.filter_name, self.matches_only, self.invert_filter,
                             self.bitflag_filter_item)
        order = sort_order(items, self.sort_key, self.reverse_order,
                           getattr(data, "results_higher_is_better", False))
        return flags, order


CLASSES = (MOTIONINDEX_UL_results,)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        if getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)
