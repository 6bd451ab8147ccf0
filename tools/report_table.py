"""Markdown tables of an evaluation's report.json, for docs/evaluation.md: AP per technique and query, and
the thesis's ratios with precision, recall and F1 per technique.

    .venv/bin/python tools/report_table.py report/report.json
"""

import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))

from motion_index.indexers.evaluation.report import ReportError, read_report  # noqa: E402


def fmt(v):
    return "n/a" if v is None else f"{v:.3f}"


def main(path):
    try:
        r = read_report(path)
    except ReportError as e:
        print(f"report_table: {e}", file=sys.stderr)
        return 2
    names = [q["name"] for q in r["queries"]]
    techs = r["techniques"]
    print("| technique | " + " | ".join(names) + " | mean AP |")
    print("|---" * (len(names) + 2) + "|")
    random_row = None
    for name, t in techs.items():
        aps = {q["query"]: q["ap"] for q in t["queries"]}
        print(f"| {name} | " + " | ".join(fmt(aps.get(n)) for n in names) + f" | **{fmt(t['overall']['map'])}** |")
        random_row = {q["query"]: q["random_ap"] for q in t["queries"]}, t["overall"]["random_map"]
    aps, mean = random_row
    print("| random ranking | " + " | ".join(fmt(aps.get(n)) for n in names) + f" | {fmt(mean)} |")
    print()
    print("| technique | thesis FP ratio | thesis FN ratio | precision | recall | F1 | seconds (7 queries) |")
    print("|---|---|---|---|---|---|---|")
    for name, t in techs.items():
        o = t["overall"]
        print(f"| {name} | {fmt(o['thesis_fp_ratio'])} | {fmt(o['thesis_fn_ratio'])} | {fmt(o['precision'])} | "
              f"{fmt(o['recall'])} | {fmt(o['f1'])} | {o['seconds']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "report/report.json"))
