"""labels.tsv input: one subject however its number is spelled (folds and cross-subject AP keep a
person on one side), and frame counts and rates that are not numbers are refused by line and field."""

import numpy as np
import pytest

from motion_index.indexers.evaluation import folds as F
from motion_index.indexers.evaluation.score_table import ScoreTable, Segment
from motion_index.indexers.library.labels import LabelsError, read_labels

HEADER = "clip\tsubject\tframes\tfps\tcmu_description\tclasses\n"


def write(tmp_path, rows):
    path = tmp_path / "labels.tsv"
    path.write_text(HEADER + "".join("\t".join(r) + "\n" for r in rows))
    return path


def test_a_subject_spelled_two_ways_is_one_subject(tmp_path):
    # subject 7 as "07", "7" and (no subject cell) the clip id's "07"; 8 as "8" and "008"; a
    # subject that is not a number keeps its spelling, and "S7" is not "S07"
    path = write(tmp_path, [("07_01", "07", "316", "120", "walk", "walk"),
                            ("07_02", "7", "316", "120", "walk", "walk"),
                            ("07_03", "", "316", "120", "jump", "jump"),
                            ("08_01", "8", "316", "120", "walk", "walk"),
                            ("08_02", "008", "316", "120", "jump", "jump"),
                            ("x_1", "S7", "316", "120", "walk", "walk"),
                            ("x_2", "S07", "316", "120", "jump", "jump")])
    labels = read_labels(path)
    person = {"07_01": 7, "07_02": 7, "07_03": 7, "08_01": 8, "08_02": 8, "x_1": "S7", "x_2": "S07"}
    for a in labels:
        for b in labels:
            assert (labels[a].actor == labels[b].actor) == (person[a] == person[b]), (a, b)
    assert labels["07_02"].actor == "07" and labels["x_2"].actor == "S07"

    # the fold protocol sees three subjects, holds 07_01 and 07_02 out together, and a query of
    # 07_01 ranks no clip of subject 7 for its cross-subject AP
    clips = list(labels)
    segs = [Segment(c, c, 1, 100) for c in clips]
    good = np.random.default_rng(0).standard_normal((len(clips), len(clips)))
    table = ScoreTable("m", clips, segs, good, good > 0)
    data = F.Labelled({"m": table}, {c: labels[c].classes for c in clips}, {c: labels[c].actor for c in clips})
    assert len(data.subjects()) == 4 and len(F.subject_folds(data.subjects())) == 4
    held = next(f for f in F.subject_folds(data.subjects()) if labels["07_01"].actor in f)
    train = data.train_view(held)
    assert not {"07_01", "07_02", "07_03"} & set(train.clips)
    assert {s.clip for s in data.test_view(held).segments} == {"07_01", "07_02", "07_03"}
    keep, _, rows = data.masks(cross=True)
    for u, r in enumerate(rows):
        if clips[r] == "07_01":
            assert [c for c, k in zip(clips, keep[u]) if k] == ["08_01", "08_02", "x_1", "x_2"]


@pytest.mark.parametrize("field, value", [
    ("fps", "nan"), ("fps", "NaN"), ("fps", "inf"), ("fps", "-inf"), ("fps", "Infinity"), ("fps", "-120"),
    ("fps", "1_20"), ("fps", "\uff11\uff12\uff10"), ("fps", "fast"),
    ("frames", "nan"), ("frames", "inf"), ("frames", "-316"), ("frames", "3.5"), ("frames", "1_000"),
])
def test_frames_and_fps_that_are_no_count_or_rate_are_refused(tmp_path, field, value):
    row = {"frames": "316", "fps": "120"} | {field: value}
    path = write(tmp_path, [("07_01", "07", "316", "120", "walk", "walk"),
                            ("07_02", "07", row["frames"], row["fps"], "walk", "walk")])
    with pytest.raises(LabelsError) as e:
        read_labels(path)
    assert e.value.path == str(path) and e.value.line == 3
    assert e.value.reason.startswith(field) and repr(value) in e.value.reason, e.value.reason


def test_frames_and_fps_that_are_numbers_are_read(tmp_path):
    path = write(tmp_path, [("07_01", "07", "316", "120", "walk", "walk"),
                            ("07_02", "07", "", "", "walk", "walk"),
                            ("07_03", "07", "0", "29.97", "walk", "walk"),
                            ("07_04", "07", "12", "1e2", "walk", "walk")])
    got = {c: (lb.frames, lb.fps) for c, lb in read_labels(path).items()}
    assert got == {"07_01": (316, 120.0), "07_02": (0, 0.0), "07_03": (0, 29.97), "07_04": (12, 100.0)}
