"""The README's results tables from the JSON files ``planrl evaluate --out`` wrote.

    python -m benchmarks.baselines_table docs/results/baselines
    python -m benchmarks.baselines_table docs/results/long_run/best --tags mode sampled

Reads ``<suite>_<tag>.json`` (tags: the scripted expert's action modes by default, or e.g. how a
checkpoint acted) for the procedural, NoCrash and Leaderboard suites and prints one markdown row per
file found, plus the 76 Leaderboard routes pooled (means over routes, counts per km over all
kilometres), with each row's failure categories: the infractions that failed a route, or how it ended.
Files of ``planrl evaluate --repetitions N`` give each column as mean±std over the repetitions (the
failure categories count every drive).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

from common.evaluation import summarize_repetitions
from common.results import PAPER_COLUMNS, format_cell
from common.sim.metrics import record_from_dict

ROWS = (
    ("procedural_eval (24)", ("procedural_eval",)),
    ("NoCrash regular Town01", ("nocrash_regular_Town01",)),
    ("NoCrash regular Town02", ("nocrash_regular_Town02",)),
    ("NoCrash dense Town01", ("nocrash_dense_Town01",)),
    ("NoCrash dense Town02", ("nocrash_dense_Town02",)),
    ("Leaderboard testing (26)", ("leaderboard_testing",)),
    ("Leaderboard training (50)", ("leaderboard_training",)),
    ("Leaderboard all (76)", ("leaderboard_testing", "leaderboard_training")),
)
TAGS = ("control", "plan")
"""The scripted expert's files: its action modes."""
CAUSES = {"collisions_vehicle": "vehicle collision", "collisions_pedestrian": "pedestrian collision",
          "collisions_static": "off-road", "red_lights": "red light", "stop_signs": "stop sign"}

def failure_categories(records: list[dict]) -> str:
    """'vehicle collision 4, timeout 1': per failed route, what failed it, most frequent first."""
    causes: Counter[str] = Counter()
    for record in records:
        if not record["success"]:
            causes.update([CAUSES[kind] for kind in CAUSES if record[kind]] or [record["ended_by"] or "incomplete"])
    return ", ".join(f"{cause} {count}" for cause, count in causes.most_common())


def table(folder: Path, tags: tuple[str, ...] = TAGS) -> str:
    lines = ["| suite | driver | " + " | ".join(header for _, header, _ in PAPER_COLUMNS) + " | failure categories |",
             "|---|---|" + "---|" * (len(PAPER_COLUMNS) + 1)]
    for label, suites in ROWS:
        for tag in tags:
            paths = [folder / f"{suite}_{tag}.json" for suite in suites]
            if not all(path.is_file() for path in paths):
                continue
            records = [record for path in paths for record in json.loads(path.read_text())["routes"]]
            summary = summarize_repetitions([record_from_dict(record) for record in records])
            cells = [format_cell(summary, column) for column in PAPER_COLUMNS]
            lines.append(f"| {label} | {tag} | " + " | ".join(cells) + f" | {failure_categories(records)} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.baselines_table", description=__doc__.split("\n")[0])
    parser.add_argument("folder", type=Path, help="where the planrl evaluate JSON files are")
    parser.add_argument("--tags", nargs="+", default=list(TAGS),
                        help="the <tag> of the <suite>_<tag>.json files, one row each (default: control plan)")
    args = parser.parse_args(argv)
    if not args.folder.is_dir():
        print(f"baselines_table: no folder {args.folder}", file=sys.stderr)
        return 2
    print(table(args.folder, tuple(args.tags)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
