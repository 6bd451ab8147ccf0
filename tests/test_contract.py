"""The technique contract, one check run over every built-in technique on real clips.

``prepare(entries, joints, motion)`` once, ``search(query, prepared, top, joints)`` per query: the
prepared search equals the technique's plain reference search (``_search_plain``: every clip scored
one by one, no pruning, no shared structure); ``top`` keeps the best ``top`` of the full ranking and
a ``top`` larger than the library gives all of it; body parts; an empty and a one-clip library; a
prepared object is reused as it is and a plain list of entries gives the same results; a search
leaves no state on the technique."""

import math

import pytest

from motion_index.indexers import technique
from motion_index.indexers.library.index import LibraryIndex
from motion_index.indexers.registry import MODULES, TECHNIQUES, names

LIBRARY_CLIPS = ("02_01", "05_03", "07_01", "09_06", "35_01")


def built_in():
    return [n for n in names() if TECHNIQUES[n].__module__.split(".indexers.", 1)[-1] in MODULES]


@pytest.fixture(scope="module")
def library(cmu, tmp_path_factory, linked_library):
    lib = linked_library(tmp_path_factory.mktemp("contract") / "lib", LIBRARY_CLIPS)
    index = LibraryIndex(lib, cache=lib.parent / "cache")
    queries = [index.query(str(cmu / "asfamc" / "35" / "35_02.amc")),  # not in the library
               index.query("07_01:60-240")]                                # a library clip's frames
    yield index, queries
    index.close()


def rows(matches):
    return [(m.clip, m.start, m.end, m.match) for m in matches]


def same(a, b):
    assert rows(a) == rows(b)
    assert all(math.isclose(x.score, y.score, rel_tol=1e-9, abs_tol=1e-12) for x, y in zip(a, b))


def test_every_built_in_technique_is_checked():
    assert set(built_in()) == {"pca_svd", "ppca", "features", "dtw_quat", "dtw_3d", "fusion"}


@pytest.mark.parametrize("name", ["pca_svd", "ppca", "features", "dtw_quat", "dtw_3d", "fusion"])
def test_technique_contract(library, name):
    index, queries = library
    tech = technique(name)
    entries = index.entries(tech, workers=1)
    assert [e.clip for e in entries] == sorted(LIBRARY_CLIPS)
    state = dict(vars(tech))
    prepared = index.prepare(tech, entries)
    assert tech.prepared(prepared) is prepared
    n = len(entries)
    for q in queries:
        for joints in (None, "legs"):
            p = tech.prepared(prepared, joints)
            full = tech.search(q, p, top=None, joints=joints)
            assert sorted(m.clip for m in full) == sorted(LIBRARY_CLIPS)  # every clip once
            same(full, tech._search_plain(q, p, None, joints))               # the reference
            for top in (1, 3, n, n + 4):
                got = tech.search(q, p, top=top, joints=joints)
                assert len(got) == min(top, n)
                want = full[:top]
                assert [m.score for m in got] == pytest.approx([m.score for m in want], rel=1e-9)
                by_clip = {m.clip: m for m in full}
                for m in got:  # tied scores may list clips in another order, never other scores
                    assert m.score == pytest.approx(by_clip[m.clip].score, rel=1e-9)
        # a plain list of entries is prepared on the spot and gives the same ranking (no motion
        # source: fusion's feedback needs the library's, so compare it without feedback)
        plain = tech if name != "fusion" else technique(name, feedback=0)
        same(plain.search(q, entries, top=None), plain.search(q, index.prepare(plain, entries), top=None))
    # empty and one-clip libraries
    assert tech.search(queries[0], tech.prepare([]), top=5) == []
    assert tech.search(queries[0], [], top=None) == []
    one = [e for e in entries if e.clip == "35_01"]
    got = tech.search(queries[0], index.prepare(tech, one), top=10)
    assert [m.clip for m in got] == ["35_01"]
    # a clip's score does not depend on the other clips (fusion's ranks do, and dtw_3d's two-way
    # scores are standardised against the library's reference clips)
    if name != "fusion" and not float(tech.params.get("two_way") or 0):
        full = {m.clip: m.score for m in tech.search(queries[0], prepared, top=None)}
        assert got[0].score == pytest.approx(full["35_01"], rel=1e-9)
    # no per-library or per-search state on the technique
    assert vars(tech).keys() == state.keys()
    assert all(vars(tech)[k] is v for k, v in state.items())


def test_a_library_read_again_reuses_its_prepared_view(library):
    """The panel reads the entries again for every search: the same clips with the same content
    digests get the Prepared made before (dtw_3d's reference statistics are kept with it); other
    clips or other content get a new one."""
    index, _ = library
    tech = technique("dtw_3d")
    first = index.entries(tech, workers=1)
    again = index.entries(tech, update=False)
    assert len(again) == len(LIBRARY_CLIPS) and first is not again and all(e.content for e in again)
    p = index.prepare(tech, first)
    assert index.prepare(tech, again) is p
    fewer = again[:-1]
    assert index.prepare(tech, fewer) is not p
    changed = [type(e)(**{**vars(e), "content": e.content + "x"}) if i == 0 else e for i, e in enumerate(again)]
    assert index.prepare(tech, changed) is not index.prepare(tech, fewer)
    assert index.prepare(tech, changed).entries[0].content.endswith("x")
