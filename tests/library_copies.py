"""Small writable libraries for the library tests: copies of a few short shared clips in CMU layout."""

import shutil

SMALL = {"07": ["07_09", "07_10", "07_11"], "09": ["09_06"], "02": ["02_02"]}


def make_library(cmu, root, clips=SMALL):
    """A copy of ``clips`` ({subject: [clip ids]}) and their ASFs under ``root`` (copies, not links,
    so a test may change them)."""
    for subject, names in clips.items():
        folder = root / subject
        folder.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(cmu / "asfamc" / subject / f"{subject}.asf", folder / f"{subject}.asf")
        for n in names:
            shutil.copyfile(cmu / "asfamc" / subject / f"{n}.amc", folder / f"{n}.amc")
    return root
