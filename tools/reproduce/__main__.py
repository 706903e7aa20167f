"""Command line: ``python -m tools.reproduce chapter3 chapter4 chapter5 robustness``."""

from __future__ import annotations

import argparse
import importlib
import inspect
import sys
from pathlib import Path

from tools.reproduce.report import print_case_tables, write_json

CHAPTERS = ("chapter3", "chapter4", "chapter5", "robustness")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tools.reproduce",
        description="Reproduce the thesis's case studies and print the results table.",
    )
    parser.add_argument("chapters", nargs="+", choices=CHAPTERS, help="which chapters to run")
    parser.add_argument("--json", type=Path, help="write the result rows as a JSON list here")
    parser.add_argument("--figures", type=Path, help="write PNG figures into this directory")
    parser.add_argument(
        "--quick", action="store_true", help="chapter 5: one seed, sea states 1 and 6 only"
    )
    parser.add_argument(
        "--seeds", type=int, help="chapter 5: seeds 1 to N only (default: the campaign's 20)"
    )
    parser.add_argument("--workers", type=int, help="chapter 5, robustness: processes (cores)")
    parser.add_argument(
        "--out",
        type=Path,
        help="chapter 5: the campaign's directory; its rows are kept and reused "
        "(default: a temporary one)",
    )
    args = parser.parse_args(argv)
    if any(v is not None and v < 1 for v in (args.seeds, args.workers)):
        parser.error("--seeds and --workers must be >= 1")
    options = {
        "figures": args.figures,
        "quick": args.quick,
        "seeds": args.seeds,
        "workers": args.workers,
        "out": args.out,
    }

    rows, printed = [], []
    for name in dict.fromkeys(args.chapters):
        module = importlib.import_module(f"tools.reproduce.{name}")
        # Each chapter takes the options it has (chapters 3 and 4 run in seconds, serially).
        accepted = inspect.signature(module.run).parameters
        given = {k: v for k, v in options.items() if k in accepted and v is not None}
        chapter_rows = module.run(**given)
        rows.extend(chapter_rows)
        # Chapters with many runs per table cell print a summary; the JSON keeps every run.
        summary = getattr(module, "summary_rows", None)
        printed.extend(summary(chapter_rows) if summary else chapter_rows)
    print(print_case_tables(printed))
    if args.json:
        write_json(rows, args.json)
        print(f"\nwrote {len(rows)} rows to {args.json}")
    if args.figures:
        print(f"figures in {args.figures}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
