"""The `pepper-grasp` command line."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from backend.config import load_settings


def _bench_ik(args: argparse.Namespace) -> int:
    from backend.benchmarks.ik_bench import format_report, run_ik_bench

    report = run_ik_bench(args.targets, args.seed, load_settings(args.config), quiet=args.json and not args.progress)
    print(json.dumps(report) if args.json else format_report(report))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pepper-grasp", description="Find, approach and grasp objects with Pepper.")
    parser.add_argument("--config", help="settings file (TOML); default $PEPPER_GRASP_CONFIG or ./pepper-grasp.toml")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    bench = commands.add_parser("bench", help="benchmarks that print figures")
    benches = bench.add_subparsers(dest="bench", required=True, metavar="BENCH")
    ik = benches.add_parser("ik", help="whole-body IK (placo) against pybullet IK and CCD on table-edge grasps")
    ik.add_argument("--targets", type=int, default=500, help="number of seeded grasp targets (default 500)")
    ik.add_argument("--seed", type=int, default=0)
    ik.add_argument("--json", action="store_true", help="print one JSON object")
    ik.add_argument("--progress", action="store_true", help="show progress bars even with --json")
    ik.set_defaults(run=_bench_ik)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "targets", 1) < 1:
        print("pepper-grasp: --targets must be at least 1", file=sys.stderr)
        return 2
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
