"""The evaluation report: report.json (every number) and report.html (inline SVG bar charts and
tables, one self-contained file readable in any browser, no Blender or scripts needed)."""

import html
import json
import math
import os

from ..atomic import atomic_write, check_writable
from ...io_amc.errors import MotionIndexError

_FILE_MODE = 0o644  # mkstemp makes private files; a report is meant to be shared
COLOURS = ("#4e79a7", "#e15759", "#59a14f", "#f28e2b", "#76b7b2", "#b07aa1", "#9c755f")


def _fmt(v, pct=False):
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{100 * v:.1f}%" if pct else f"{v:.3f}"
    return str(v)


def svg_bars(title, categories, series, ymax=None, percent=True, width=None, height=260):
    """A grouped bar chart as SVG text. ``series`` is [(name, [value or None per category])];
    missing values are marked n/a."""
    esc = html.escape
    values = [v for _, vals in series for v in vals if v is not None]
    top = ymax if ymax is not None else max([1.0 if percent else 0.0] + values) or 1.0
    ns = max(1, len(series))
    group = max(72, 18 * ns + 16)
    left, right, bottom, head = 48, 12, 54, 28 + 16 * ((ns + 2) // 3)
    width = width or max(left + right + group * max(1, len(categories)), int(7.5 * len(title)) + 20)
    plot_h = height - bottom - head
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
           f'viewBox="0 0 {width} {height}" role="img" aria-label="{esc(title)}" '
           'font-family="sans-serif" font-size="11">',
           f'<text x="{width / 2:.0f}" y="14" text-anchor="middle" font-size="13" font-weight="bold">'
           f'{esc(title)}</text>']
    for i, (name, _) in enumerate(series):  # legend
        x, y = left + (i % 3) * 150, 24 + 16 * (i // 3)
        out.append(f'<rect x="{x}" y="{y}" width="10" height="10" fill="{COLOURS[i % len(COLOURS)]}"/>'
                   f'<text x="{x + 14}" y="{y + 9}">{esc(name)}</text>')
    for k in range(5):  # axis and grid
        v = top * k / 4
        y = head + plot_h - plot_h * k / 4
        label = f"{100 * v:.0f}%" if percent else f"{v:.3g}"
        out.append(f'<line x1="{left}" y1="{y:.1f}" x2="{width - right}" y2="{y:.1f}" stroke="#ddd"/>'
                   f'<text x="{left - 4}" y="{y + 4:.1f}" text-anchor="end">{label}</text>')
    bw = (group - 16) / ns
    for c, cat in enumerate(categories):
        gx = left + c * group + 8
        for s, (name, vals) in enumerate(series):
            v = vals[c] if c < len(vals) else None
            x = gx + s * bw
            if v is None:
                out.append(f'<text x="{x + bw / 2:.1f}" y="{head + plot_h - 3}" text-anchor="middle" '
                           f'font-size="8" fill="#888">n/a</text>')
                continue
            h = plot_h * min(v, top) / top
            out.append(f'<rect x="{x:.1f}" y="{head + plot_h - h:.1f}" width="{bw - 1:.1f}" height="{h:.1f}" '
                       f'fill="{COLOURS[s % len(COLOURS)]}"><title>{esc(name)} / {esc(str(cat))}: '
                       f'{_fmt(v, percent)}</title></rect>')
        out.append(f'<text x="{gx + (group - 16) / 2:.1f}" y="{head + plot_h + 14}" text-anchor="middle">'
                   f'{esc(str(cat))}</text>')
    out.append(f'<line x1="{left}" y1="{head + plot_h}" x2="{width - right}" y2="{head + plot_h}" stroke="#333"/>')
    out.append("</svg>")
    return "\n".join(out)


_COLUMNS = (("matched", "matched", False), ("relevant", "relevant", False), ("tp", "TP", False),
            ("fp", "FP", False), ("fn", "FN", False), ("tn", "TN", False),
            ("thesis_fp_ratio", "thesis FP ratio", True), ("thesis_fn_ratio", "thesis FN ratio", True),
            ("precision", "precision", True), ("recall", "recall", True), ("f1", "F1", True),
            ("ap", "AP", True), ("random_ap", "random AP", True), ("seconds", "search s", False))


def _table(rows, first):
    esc = html.escape
    head = "".join(f"<th>{esc(t)}</th>" for _, t, _ in _COLUMNS)
    body = []
    for name, row in rows:
        cells = "".join(f"<td>{_fmt(row.get(k), pct)}</td>" for k, _, pct in _COLUMNS)
        body.append(f"<tr><th>{esc(name)}</th>{cells}</tr>")
    return f"<table><tr><th>{esc(first)}</th>{head}</tr>{''.join(body)}</table>"


def render_html(result):
    esc = html.escape
    techs = result["techniques"]
    names = list(techs)
    queries = [q["name"] for q in result["queries"]]
    parts = ["<!DOCTYPE html><html><head><meta charset='utf-8'><title>Motion Index evaluation</title>",
             f"<meta name='generator' content='{GENERATOR}'>",
             "<style>body{font-family:sans-serif;margin:2em;max-width:1200px}table{border-collapse:collapse;"
             "margin:1em 0;font-size:12px}td,th{border:1px solid #ccc;padding:3px 6px;text-align:right}"
             "th:first-child{text-align:left}svg{margin:0.5em 1em 0.5em 0}.note{color:#555;font-size:13px}"
             "</style></head><body>",
             "<h1>Motion Index: evaluation of the indexing techniques</h1>",
             f"<p class='note'>Library <code>{esc(str(result['library']))}</code>, {result['clips']} clips, "
             f"{len(queries)} queries. A clip is relevant when its classes contain the query's class; the "
             "query's own clip is left out. Thesis ratios (Bhatia 2010, section 5.2): false positive ratio "
             "= FP / annotated positives, false negative ratio = FN / annotated negatives. Precision, recall "
             "and F1 use each technique's own match decisions; AP uses the full ranking; random AP is the "
             "exact expected AP of a random ranking.</p>"]
    parts.append("<h2>Overall (figures 5.12 and 5.13 of the thesis)</h2>")
    overall = [techs[n]["overall"] for n in names]
    parts.append(svg_bars("False positive ratio per technique", names,
                          [("thesis FP ratio", [o["thesis_fp_ratio"] for o in overall])]))
    parts.append(svg_bars("False negative ratio per technique", names,
                          [("thesis FN ratio", [o["thesis_fn_ratio"] for o in overall])]))
    parts.append(svg_bars("Mean average precision per technique", names,
                          [("mAP", [o["map"] for o in overall]), ("random mAP", [o["random_map"] for o in overall])],
                          ymax=1.0))
    parts.append(svg_bars("Precision, recall, F1 per technique (all queries pooled)", names,
                          [("precision", [o["precision"] for o in overall]), ("recall", [o["recall"] for o in overall]),
                           ("F1", [o["f1"] for o in overall])], ymax=1.0))
    parts.append(_table([(n, {**techs[n]["overall"], "ap": techs[n]["overall"]["map"],
                              "random_ap": techs[n]["overall"]["random_map"],
                              "matched": sum(q["matched"] for q in techs[n]["queries"]),
                              "relevant": sum(q["relevant"] for q in techs[n]["queries"])}) for n in names],
                        "technique (AP = mAP)"))
    parts.append("<h2>Per technique and query (figures 5.2 to 5.11 of the thesis)</h2>")
    for n in names:
        t = techs[n]
        rows = {r["query"]: r for r in t["queries"]}
        per = [rows.get(q, {}) for q in queries]
        parts.append(f"<h3>{esc(t['title'])} (<code>{esc(n)}</code>)</h3>")
        parts.append(f"<p class='note'>parameters: <code>{esc(json.dumps(t['params'], sort_keys=True))}</code>; "
                     f"index load/build {t['index_seconds']:.2f} s</p>")
        parts.append(svg_bars(f"False negatives for {t['title']}", queries,
                              [("thesis FN ratio", [r.get("thesis_fn_ratio") for r in per])]))
        parts.append(svg_bars(f"False positives for {t['title']}", queries,
                              [("thesis FP ratio", [r.get("thesis_fp_ratio") for r in per])]))
        parts.append(svg_bars(f"Average precision for {t['title']}", queries,
                              [("AP", [r.get("ap") for r in per]), ("random AP", [r.get("random_ap") for r in per])],
                              ymax=1.0))
        parts.append(_table([(q, rows.get(q, {})) for q in queries], "query"))
    parts.append("<h2>Queries</h2><table><tr><th>query</th><th>clip</th><th>frames</th><th>class</th></tr>")
    for q in result["queries"]:
        parts.append(f"<tr><th>{esc(q['name'])}</th><td>{esc(q['clip'])}</td><td>{q['start']}-{q['end']}</td>"
                     f"<td>{esc(q['class'])}</td></tr>")
    parts.append("</table></body></html>")
    return "\n".join(parts)


def _atomic_write(path, text):
    atomic_write(path, lambda f: f.write(text), binary=False, mode=_FILE_MODE)


def json_safe(obj):
    """The same data with non-finite floats as strings ("inf", "nan") so the JSON is standard."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        return json_safe(obj.item())
    return obj


GENERATOR = "motion_index evaluate"
# the layout of report.json; a report of the generator without "format" (written before the key
# was) has the layout of format 1. Raise it when a key changes meaning or goes.
REPORT_FORMAT = 1
_HTML_TITLE = "<title>Motion Index evaluation</title>"


class ReportError(MotionIndexError):
    """A report that cannot be written (a file of the same name that evaluate did not write) or
    read (a file that is not a report of this format)."""


def _report_problem(data):
    """Why the decoded JSON ``data`` is not a report of this format, or None when it is one."""
    if not isinstance(data, dict) or data.get("generator") != GENERATOR:
        return f"not an evaluation report (no \"generator\": \"{GENERATOR}\" in it)"
    fmt = data.get("format", REPORT_FORMAT)
    if isinstance(fmt, bool) or fmt != REPORT_FORMAT:
        return (f"an evaluation report of format {repr(fmt)[:20]}, which this version does not read "
                f"(it writes and reads format {REPORT_FORMAT})")
    return None


def read_report(path):
    """The report.json at ``path`` as a dict; ReportError naming the file when it cannot be read
    or is not a report of :data:`REPORT_FORMAT` (any JSON with the report's keys is not one)."""
    if os.path.exists(path) and not os.path.isfile(path):   # a FIFO would block the read
        raise ReportError("not a regular file, so not an evaluation report", path)
    try:
        with open(path, "rb") as f:
            data = json.loads(f.read().decode("utf-8"))
    except OSError as e:
        raise ReportError(f"cannot read: {e.strerror or e}", path) from None
    except (UnicodeDecodeError, ValueError, RecursionError):
        raise ReportError("not an evaluation report (not JSON text)", path) from None
    problem = _report_problem(data)
    if problem:
        raise ReportError(problem, path)
    return data


def _not_ours(path):
    """Why the existing file ``path`` is not an earlier report of ``evaluate`` (which it may
    replace), or None when it is: report.json with the generator and this format, report.html
    with its title."""
    if not os.path.isfile(path) or os.path.islink(path):
        return "not an evaluation report"
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16 if path.endswith(".html") else 64 << 20)
    except OSError:
        return "not an evaluation report"
    if path.endswith(".html"):
        return None if _HTML_TITLE.encode() in head[:4096] else "not an evaluation report"
    try:
        data = json.loads(head.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):   # a user's file, nested past the stack
        return "not an evaluation report"
    return _report_problem(data)


def check_report_folder(out_dir):
    """(report.json, report.html) paths in ``out_dir``; raises :class:`ReportError` when either
    exists and is not an earlier report (``evaluate`` checks before it runs, and again on writing)."""
    if os.path.lexists(out_dir) and not os.path.isdir(out_dir):
        raise ReportError("is not a folder; --out names the folder for report.json and report.html", out_dir)
    paths = (os.path.join(out_dir, "report.json"), os.path.join(out_dir, "report.html"))
    for path in paths:
        why = _not_ours(path) if os.path.lexists(path) else None
        if why:
            raise ReportError(f"{why}, so it is not replaced; choose another --out folder", path)
    check_writable(out_dir, "the report", ReportError)   # found only after the whole run before
    return paths


def write_report(result, out_dir):
    """Write report.json and report.html into ``out_dir``; returns their paths. A file of either
    name that is not an earlier report is left alone: the report is refused before anything is
    written, naming the file."""
    js, page = check_report_folder(out_dir)
    # both texts before either file: a page that failed to render (or Ctrl-C then) left a new
    # report.json beside the earlier run's report.html
    text = json.dumps(json_safe({"generator": GENERATOR, "format": REPORT_FORMAT} | dict(result)), indent=1,
                      allow_nan=False)
    markup = render_html(result)
    _atomic_write(js, text)
    _atomic_write(page, markup)
    return js, page
