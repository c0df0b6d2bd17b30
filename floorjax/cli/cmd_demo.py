"""``floorjax demo``: the main job end to end; writes a markdown report with figures and prints where it is."""

from __future__ import annotations

import sys

NAME = "demo"
HELP = "run every stage end to end on built-in synthetic data (and real data with --data) and write a report"


def add_arguments(p) -> None:
    p.add_argument("--out", default="out/demo", help="report folder (default out/demo)")
    p.add_argument("--data", default=None, help="a real data folder (e.g. ../shared/data) to include real frames")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="fewer frames and particles (for tests)")
    p.add_argument("--json", action="store_true", help="print {report, failed, summary} as one JSON object")


def run(args) -> int:
    from floorjax.cli._common import emit_json
    from floorjax.demo.run import run_demo

    path, failed, summary = run_demo(args.out, args.data, seed=args.seed, quick=args.quick)
    if args.json:
        emit_json({"report": str(path), "failed": failed, "summary": summary})
    else:
        print(f"report written to {path}")
        if failed:
            print(f"failed sections: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0
