"""File > Import > Acclaim (.asf/.amc): the operator, its drag-and-drop handler and menu entry."""

import os

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,
                       IntProperty, StringProperty)
from bpy_extras.io_utils import ImportHelper, poll_file_object_drop

from ..io_amc import AcclaimError
from ..io_amc.errors import MotionIndexError
from ..io_amc.symlinks import own_asf
from . import importer


def group_files(paths):
    """{asf_path: [amc_paths]} for a selection: one ASF takes every AMC; otherwise each AMC
    finds its ASF with ``find_asf`` (subject number, longest name prefix, only ASF; its folder, then
    the parent). An ASF without motions gives a rest armature. A file selected twice (also as
    ``./x.amc`` and ``x.amc``) is imported once."""
    seen = {}
    for p in paths:
        seen.setdefault(os.path.normcase(os.path.abspath(p)), p)
    paths = list(seen.values())
    asfs = [p for p in paths if p.lower().endswith(".asf")]
    amcs = [p for p in paths if p.lower().endswith(".amc")]
    other = [p for p in paths if p not in asfs and p not in amcs]
    folders = [p for p in other if os.path.isdir(p)]
    if folders:   # the file browser's Import with no file chosen gives its folder
        raise AcclaimError(folders[0], None, "a folder: select the .asf and .amc files in it")
    if other:
        raise AcclaimError(other[0], None, "not an .asf or .amc file")
    gone = [p for p in paths if not os.path.isfile(p)]
    if gone:
        raise AcclaimError(gone[0], None, "no such file" if not os.path.exists(gone[0]) else "not a file")
    groups = {os.path.abspath(a): [] for a in asfs}
    # a selected ASF is one skeleton with the ASF an AMC finds when both are one file (the AMC's
    # link points next to the real ASF, the selected one is a link to it): else it came twice
    selected = {os.path.normcase(os.path.realpath(a)): os.path.abspath(a) for a in asfs}
    listings = {}
    for amc in amcs:
        asf = asfs[0] if len(asfs) == 1 else own_asf(amc, listings)
        key = selected.get(os.path.normcase(os.path.realpath(asf)), os.path.abspath(asf))
        groups.setdefault(key, []).append(amc)
    return groups


class IMPORT_ANIM_OT_asf_amc(bpy.types.Operator, ImportHelper):
    """Import an Acclaim skeleton (.asf) and its motions (.amc) as an armature with actions"""

    bl_idname = "import_anim.asf_amc"
    bl_label = "Import Acclaim"
    bl_options = {'REGISTER', 'UNDO', 'PRESET'}

    filename_ext = ".asf"
    filter_glob: StringProperty(default="*.asf;*.amc", options={'HIDDEN'})
    files: CollectionProperty(type=bpy.types.OperatorFileListElement,
                              options={'HIDDEN', 'SKIP_SAVE'})
    directory: StringProperty(subtype='DIR_PATH', options={'HIDDEN', 'SKIP_SAVE'})

    scale_mode: EnumProperty(
        name="Scale", default='AUTO',
        items=(('AUTO', "Auto", "Meters by the ASF's :units when that gives a figure 0.3-3 m tall "
                                "(CMU: length 0.45 = 1/0.45 inch); otherwise the unit (m, cm, mm, in) "
                                "that makes it person-sized, e.g. metres for endorphin's length 0.01"),
               ('METERS', "File Units", "Meters by the ASF's :units as written, whatever size "
                                        "that gives (CMU convention for a number: 1/length inch)"),
               ('CUSTOM', "Custom", "Blender units per file unit")))
    custom_scale: FloatProperty(name="Scale Factor", default=1.0, min=1e-6, max=1e6,
                                description="Blender units per file unit")
    frame_start: IntProperty(name="Start Frame", default=1, min=-importer.MAX_FRAME, max=importer.MAX_FRAME,
                             description="Frame of the first key")
    fps_mode: EnumProperty(
        name="Frame Rate", default='CLIP',
        items=(('CLIP', "Clip", "Keep the clip's rate: the ASF's :documentation (fps:30), else an "
                                "_<fps> file-name suffix (HDM05 _120), else 120 (CMU)"),
               ('SCENE', "Scene", "Resample to the scene's frame rate"),
               ('CUSTOM', "Custom", "Resample to a custom frame rate")))
    fps: FloatProperty(name="FPS", default=30.0, min=1.0, max=1000.0)
    set_scene_fps: BoolProperty(name="Set Scene Frame Rate", default=True,
                                description="Set the scene's frame rate and range to the motion's")
    rotation_mode: EnumProperty(
        name="Rotation", default='QUATERNION',
        items=(('QUATERNION', "Quaternion", "Quaternion keys (slerp-safe, default)"),
               ('EULER', "Euler", "The AMC's own angles as Euler keys (exact)")))
    use_limits: BoolProperty(name="Bone Limits", default=False,
                             description="Add the ASF joint limits as Limit Rotation constraints")
    keep_complete: BoolProperty(name="Keep complete frames", default=False,
                                description="Import the complete frames of a truncated AMC "
                                            "instead of rejecting it")

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(self, "scale_mode")
        if self.scale_mode == 'CUSTOM':
            layout.prop(self, "custom_scale")
        layout.prop(self, "frame_start")
        layout.prop(self, "fps_mode")
        if self.fps_mode == 'CUSTOM':
            layout.prop(self, "fps")
        layout.prop(self, "set_scene_fps")
        layout.prop(self, "rotation_mode")
        layout.prop(self, "use_limits")
        layout.prop(self, "keep_complete")

    def invoke(self, context, event):
        if self.properties.is_property_set("filepath") or len(self.files):
            return self.invoke_popup(context)  # drag and drop
        return ImportHelper.invoke(self, context, event)

    def selected_paths(self):
        if self.files and self.directory:
            paths = [os.path.join(self.directory, f.name) for f in self.files if f.name]
            if paths:
                return paths
        return [self.filepath] if self.filepath else []

    def import_options(self, context):
        scale = {'AUTO': importer.AUTO, 'METERS': importer.UNITS}.get(self.scale_mode, self.custom_scale)
        if self.fps_mode == 'CLIP':
            fps = None
        elif self.fps_mode == 'SCENE':
            fps = context.scene.render.fps / context.scene.render.fps_base
        else:
            fps = self.fps
        return dict(scale=scale, frame_start=self.frame_start, fps=fps,
                    set_scene_fps=self.set_scene_fps, rotation_mode=self.rotation_mode,
                    use_limits=self.use_limits)

    def execute(self, context):
        try:
            paths = self.selected_paths()
            if not paths:
                raise AcclaimError(self.directory or None, None, "no file selected")
            groups = group_files(paths)
            parsed = [importer.parse(asf, amcs, self.keep_complete) for asf, amcs in groups.items()]
            options = self.import_options(context)
            notes = [importer.import_notes(skeleton, clips, options["scale"]) for skeleton, clips in parsed]
            created = importer.Created()
            try:
                results = [importer.build_import(context, skeleton, clips, created=created, **options)
                           for skeleton, clips in parsed]
            except BaseException:
                created.rollback()
                raise
        except MotionIndexError as e:  # a file, a setting or the scene: the message says which
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        except Exception as e:  # never leave half an import; say what failed
            self.report({'ERROR'}, f"{type(e).__name__}: {e}")
            return {'CANCELLED'}
        n_actions = sum(len(actions) for _, actions in results)
        for warnings, _ in notes:
            for text in warnings:
                self.report({'WARNING'}, text)
        rates = "; ".join(fact for _, facts in notes for fact in facts)
        self.report({'INFO'}, f"Imported {len(results)} armature(s), {n_actions} action(s)"
                    + (f"; {rates}" if rates else ""))
        return {'FINISHED'}


class IO_FH_acclaim(bpy.types.FileHandler):
    bl_idname = "IO_FH_acclaim"
    bl_label = "Acclaim ASF/AMC"
    bl_import_operator = "import_anim.asf_amc"
    bl_file_extensions = ".asf;.amc"

    @classmethod
    def poll_drop(cls, context):
        return poll_file_object_drop(context)


def menu_import(self, context):
    self.layout.operator(IMPORT_ANIM_OT_asf_amc.bl_idname, text="Acclaim (.asf/.amc)")


CLASSES = (IMPORT_ANIM_OT_asf_amc, IO_FH_acclaim)


def register_menu():
    bpy.types.TOPBAR_MT_file_import.append(menu_import)


def unregister_menu():
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
