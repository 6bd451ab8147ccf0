"""Errors name the line an editor or ``grep -n`` shows, whatever other separators (form feed,
vertical tab, U+2028, NEL) sit inside a line, and with CR, LF or CRLF line ends."""

import pytest

from motion_index.indexers.library.labels import read_labels
from motion_index.io_amc import AcclaimError, parse_amc, parse_asf
from motion_index.io_amc.errors import MotionIndexError
from motion_index.io_amc.textfile import text_lines

SEPARATORS = ["\f", "\v", "\u2028", "\x85", "\x1c"]
ENDS = ["\n", "\r\n", "\r"]

ASF = """# a comment{sep}with a separator
:version 1.10
:name x
:units
  mass 1.0
  length 1.0
  angle deg
:root
  order TX TY TZ RX RY RZ
  axis XYZ
  position 0 0 0
  orientation 0 0 0
:bonedata
  begin
    id 1
    name a
    direction 0 1 0
    length 1
    axis 0 0 0 XYZ
    dof rx
  end
:hierarchy
  begin
    root a
  end
"""


def grep_line(text, needle, end):
    """The 1-based line of the first ``needle`` counted as grep does (by line ends only)."""
    return text[: text.index(needle)].count(end) + 1


@pytest.mark.parametrize("sep", SEPARATORS)
@pytest.mark.parametrize("end", ENDS)
def test_asf_error_line(sep, end):
    text = ASF.format(sep=sep).replace("length 1.0", "length furlong").replace("\n", end)
    with pytest.raises(AcclaimError) as err:
        parse_asf(text, "x.asf")
    assert err.value.line == grep_line(text, "length furlong", end)


@pytest.mark.parametrize("sep", SEPARATORS)
@pytest.mark.parametrize("end", ENDS)
def test_amc_error_line(sep, end):
    skel = parse_asf(ASF.format(sep=""), "x.asf")
    amc = f"# made by hand{sep}here\n:FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\na 5\n2\nroot 0 0 0 0 0 0\nb 5\n"
    text = amc.replace("\n", end)
    with pytest.raises(AcclaimError, match="unknown bone 'b'") as err:
        parse_amc(text, skel, "x.amc")
    assert err.value.line == grep_line(text, "b 5", end)


@pytest.mark.parametrize("sep", SEPARATORS)
def test_labels_error_line(tmp_path, sep):
    text = f"clip\tclasses\tframes\n01_01\twalk{sep}fast\t10\n01_02\twalk\tmany\n"
    path = tmp_path / "labels.tsv"
    path.write_text(text, encoding="utf-8", newline="")
    with pytest.raises(MotionIndexError) as err:
        read_labels(path)
    assert err.value.line == 3


def test_text_lines_matches_splitlines_on_plain_text():
    for text in ["", "a", "a\n", "a\nb", "a\r\nb\r\n", "a\rb\r", "\n\n", "a\r\n\r\nb"]:
        assert text_lines(text) == text.splitlines()
    assert text_lines("a\fb\nc\u2028d\n") == ["a\fb", "c\u2028d"]
