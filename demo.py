"""``python -m motion_index demo --out demo.blend``: import a few CMU clips headless and save them.

Reads the clips from --data, else $MOTION_INDEX_DATA, else ../shared/cmu beside the repository;
one armature per subject, one action per clip (the first active, the others muted NLA strips).
"""

import argparse
import os
import pathlib
import sys

from .indexers.registry import DEFAULT_TECHNIQUE, names
from .io_amc.errors import printable

ROOT = pathlib.Path(__file__).resolve().parent
DEFAULT_CLIPS = ("35_01", "35_02", "16_15", "07_01")


def data_dir(explicit=None):
    if explicit:
        return pathlib.Path(explicit)
    env = os.environ.get("MOTION_INDEX_DATA")
    return pathlib.Path(env) if env else ROOT.parent / "shared" / "cmu"


def main(argv=None, parser_class=argparse.ArgumentParser):
    """``parser_class``: cli.py's, whose --help fails like other output when stdout cannot take it."""
    parser = parser_class(prog="motion_index demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="demo.blend", help="the .blend to write (default demo.blend)")
    parser.add_argument("--data", help="CMU library folder holding asfamc/ (default $MOTION_INDEX_DATA "
                                       "or ../shared/cmu)")
    parser.add_argument("--clips", nargs="+", default=list(DEFAULT_CLIPS), help="clip names, e.g. 35_01")
    parser.add_argument("--technique", default=DEFAULT_TECHNIQUE, choices=names(),
                        help=f"technique for the demo search (default {DEFAULT_TECHNIQUE}, the panel's)")
    parser.add_argument("--no-search", action="store_true",
                        help="only import; skip indexing the library and finding clips like the first one")
    args = parser.parse_args(argv)
    out = os.path.abspath(args.out)
    refused = check_out(out)   # before any work: a user's file is never replaced by the demo
    if refused:
        _say(f"motion_index demo: {out}: {refused}", file=sys.stderr)
        return 1
    folder = data_dir(args.data)
    paths = [folder / "asfamc" / c.split("_")[0] / f"{c}.amc" for c in args.clips]
    missing = [p for p in paths if not p.is_file()]
    if missing:
        _say(f"motion_index demo: CMU clips not found ({missing[0]}).\n"
              "Download the ASF/AMC files from the CMU Graphics Lab Motion Capture Database,\n"
              "http://mocap.cs.cmu.edu/ (subjects 35, 16, 07), lay them out as\n"
              "<folder>/asfamc/<subject>/<subject>.asf and <subject>_<trial>.amc, and set\n"
              "MOTION_INDEX_DATA=<folder> (or pass --data <folder>).", file=sys.stderr)
        return 1
    try:
        import bpy
    except ImportError:
        _say("motion_index demo: needs Blender's Python module (pip install bpy) or blender -b",
              file=sys.stderr)
        return 1
    from .io_amc import AcclaimError, find_asf
    from .operators import importer

    bpy.ops.wm.read_factory_settings(use_empty=True)
    by_asf = {}
    try:
        for p in paths:
            by_asf.setdefault(find_asf(p), []).append(p)
        imported = []
        for k, (asf, amcs) in enumerate(by_asf.items()):
            obj, actions = importer.import_clips(bpy.context, asf, amcs, set_scene_fps=True)
            obj.location.x = 2.0 * k  # side by side
            imported.append((obj, actions))
    except AcclaimError as e:
        _say(f"motion_index demo: {e}", file=sys.stderr)
        return 1
    if not args.no_search:
        try:
            find_similar(bpy.context, folder / "asfamc", imported[0][0], args.technique)
        except RuntimeError as e:   # an operator's error report (a cache folder that cannot be used)
            _say(f"motion_index demo: {' '.join(str(e).split()).removeprefix('Error: ')}", file=sys.stderr)
            return 1
    try:
        bpy.ops.wm.save_as_mainfile(filepath=out)
    except RuntimeError as e:   # the folder went away or is read-only: Blender's reason in one line
        _say(f"motion_index demo: {out}: not saved ({' '.join(str(e).split())})", file=sys.stderr)
        return 1
    total_frames = total_seconds = 0.0
    _say(f"saved {out}")
    _say(f"{'armature':10} {'bones':>5} {'action':10} {'frames':>7} {'fps':>5} {'seconds':>8}")
    for obj, actions in imported:
        for i, a in enumerate(actions):
            frames, fps = a["frame_count"], a["frame_rate"]
            total_frames += frames
            total_seconds += frames / fps
            label = obj.name if i == 0 else ""
            bones = str(len(obj.data.bones)) if i == 0 else ""
            state = "" if i == 0 else " (NLA, muted)"
            _say(f"{label:10} {bones:>5} {a.name:10} {frames:7d} {fps:5.0f} {frames / fps:8.2f}{state}")
    _say(f"{len(imported)} armatures, {sum(len(a) for _, a in imported)} actions, "
          f"{int(total_frames)} frames, {total_seconds:.1f} s of motion")
    return 0


BLEND_MAGIC = (b"BLENDER", b"\x28\xb5\x2f\xfd", b"\x1f\x8b")   # plain, zstd- and gzip-compressed


def check_out(out):
    """Why the demo must not write ``out`` (a folder, a missing folder, an existing file that is
    not a .blend), else None."""
    if os.path.isdir(out):
        return "is a folder; --out names the .blend file to write"
    if not os.path.isdir(os.path.dirname(out)):
        return "its folder does not exist"
    if not os.path.lexists(out):
        return None
    refused = "exists and is not a .blend file, so it is not replaced; choose another --out"
    if not (os.path.isfile(out) and out.lower().endswith(".blend")):   # a FIFO is never opened
        return refused
    try:
        with open(out, "rb") as f:
            head = f.read(8)
    except OSError as e:
        return f"cannot be read ({e.strerror or e}), so it is not replaced"
    return None if head.startswith(BLEND_MAGIC) else refused


def find_similar(context, library, armature, technique):
    """Index the library (cached after the first run) and put the clips most like the first
    imported action on the NLA, as the panel's Find Similar does."""
    import time

    import bpy

    from . import register, unregister
    from .operators.selection import layer_objects

    register()
    try:
        settings = context.scene.motion_index
        settings.library_path = str(library)
        settings.technique = technique
        t0 = time.perf_counter()
        bpy.ops.motion_index.build_index()
        t1 = time.perf_counter()
        for obj in layer_objects(context.view_layer):   # a list: select_set may sync the layer
            obj.select_set(obj == armature)
        context.view_layer.objects.active = armature
        settings.query_source = "ACTION"
        settings.top_k = 5
        bpy.ops.motion_index.search()
        t2 = time.perf_counter()
        _say(f"indexed {settings.index_clips} clips of {library} with {technique} in {t1 - t0:.1f} s; "
              f"clips like {armature.animation_data.action.name} ({t2 - t1:.1f} s), now on the NLA of "
              f"the results armature:")
        for r in settings.results:
            _say(f"  {r.rank:2d} {r.clip:8} score {r.score:7.3f}  frames {r.start}-{r.end}  {r.description}")
    finally:
        unregister()


def _say(text, file=None):
    """Print ``text``, each of its lines through :func:`printable` (a path or name holding terminal
    controls shows them escaped), as the other commands do."""
    print("\n".join(printable(line) for line in str(text).split("\n")), file=file or sys.stdout)


if __name__ == "__main__":
    sys.exit(main())
