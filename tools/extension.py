"""Validate or build the extension with Blender's own tool (bl_pkg, shipped in the bpy wheel).

``build`` first downloads the wheels the manifest lists (none today: Blender ships numpy, the only
library the extension uses) and then writes one zip per platform when there are wheels
(``--split-platforms``), else one zip for every platform.
"""

import os
import pathlib
import subprocess
import sys
import tomllib

ROOT = pathlib.Path(__file__).resolve().parents[1]


def blender_ext():
    import importlib.util
    spec = importlib.util.find_spec("bpy")
    if spec is None:
        sys.exit("bpy is not installed: run `make venv` first")
    base = pathlib.Path(spec.origin).parent
    found = sorted(base.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        sys.exit(f"blender_ext.py not found under {base}")
    return found[-1]


def fetch_wheels():
    manifest = tomllib.loads((ROOT / "blender_manifest.toml").read_text())
    (ROOT / "wheels").mkdir(exist_ok=True)
    for rel in manifest.get("wheels", []):
        path = ROOT / rel
        if path.exists():
            continue
        name = path.name
        dist, version, py, abi, plat = name[:-4].split("-")
        for tag in plat.split("."):
            cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:",
                   "--python-version", py[2] + "." + py[3:], "--implementation", "cp", "--abi", abi,
                   "--platform", tag, "-d", str(ROOT / "wheels"), f"{dist}=={version}"]
            if subprocess.call(cmd) == 0 and path.exists():
                break
        if not path.exists():
            sys.exit(f"could not download {name}")


def main(argv):
    if not argv or argv[0] not in ("validate", "build"):
        sys.exit("usage: extension.py validate|build")
    fetch_wheels()
    tool = [sys.executable, str(blender_ext())]
    if argv[0] == "validate":
        return subprocess.call(tool + ["validate", str(ROOT)])
    out = ROOT / "dist"
    out.mkdir(exist_ok=True)
    split = ["--split-platforms"] if tomllib.loads((ROOT / "blender_manifest.toml").read_text()).get("wheels") else []
    code = subprocess.call(tool + ["build", "--source-dir", str(ROOT), "--output-dir", str(out)] + split)
    for z in sorted(out.glob("*.zip")):
        print(f"{z.name}: {z.stat().st_size / 1e6:.2f} MB")
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
