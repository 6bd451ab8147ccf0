"""What the fuzz tests share: a timer that fails a hanging example, the line edits every mutation
strategy makes (drop, repeat, insert, cut, swap), and the byte-level ending (a BOM, a cut that may
fall inside a line or a UTF-8 sequence)."""

import signal
from contextlib import contextmanager

from hypothesis import strategies as st

LINE_OPS = ("drop", "repeat", "insert", "cut", "swap")


@contextmanager
def time_limit(seconds=5.0, what="reader"):
    """Fail an example that runs longer than ``seconds`` (a hang), on the main thread's timer."""
    def expire(signum, frame):
        raise TimeoutError(f"{what} ran longer than {seconds} s")
    old = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def edit_lines(draw, lines, i, op, hostile, max_insert):
    """``lines`` after one of LINE_OPS at line ``i`` (``insert`` adds up to ``max_insert`` of the
    ``hostile`` tokens); returns the new list."""
    if op == "drop":
        del lines[i]
    elif op == "repeat":
        lines.insert(i, lines[i])
    elif op == "insert":
        lines.insert(i, " ".join(draw(st.lists(st.sampled_from(hostile), max_size=max_insert))))
    elif op == "cut":
        lines = lines[:i]
    else:  # swap
        j = draw(st.integers(0, len(lines) - 1))
        lines[i], lines[j] = lines[j], lines[i]
    return lines


def with_bom_or_cut(draw, data):
    """``data`` with a UTF-8 BOM in front half the time, cut short one time in ten."""
    if draw(st.booleans()):
        data = b"\xef\xbb\xbf" + data
    if draw(st.integers(0, 9)) == 0:
        data = data[:draw(st.integers(0, len(data)))]
    return data
