"""Small writable libraries for the library tests: copies of a few short shared clips in CMU layout."""

import shutil

import numpy as np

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


def assert_same_entries(got, direct):
    """``got`` ({clip: Entry}) holds the ``direct`` entries: the same clips, frames, frame maps and
    feature arrays (dtype and values)."""
    assert sorted(got) == sorted(e.clip for e in direct)
    for e in direct:
        g = got[e.clip]
        assert g.frames == e.frames and np.array_equal(g.frame_map, e.frame_map)
        assert g.features.keys() == e.features.keys()
        for k in e.features:
            assert g.features[k].dtype == e.features[k].dtype
            assert np.array_equal(g.features[k], e.features[k])
