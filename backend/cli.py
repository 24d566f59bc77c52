"""The `pepper-grasp` command line."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import pydantic

from backend.config import load_settings
from backend.errors import PepperGraspError


def _bench_ik(args: argparse.Namespace) -> int:
    from backend.benchmarks.ik_bench import format_report, run_ik_bench

    report = run_ik_bench(args.targets, args.seed, load_settings(args.config), quiet=args.json and not args.progress)
    print(json.dumps(report) if args.json else format_report(report))
    return 0


def _scenario(args: argparse.Namespace):
    from robot_adapters.sim.scenario import load_scenario

    spec = load_scenario(args.scenario)
    if getattr(args, "seed", None) is not None:
        spec = spec.model_copy(update={"seed": args.seed})
    return spec


def _sim(args: argparse.Namespace) -> int:
    from backend.benchmarks.sim_bench import snapshot

    spec = _scenario(args)
    if args.trial >= spec.trials:
        print(f"pepper-grasp: --trial must be below the scenario's {spec.trials} trials", file=sys.stderr)
        return 2
    out = snapshot(spec, args.trial, Path(args.snapshot), load_settings(args.config))
    print(f"wrote {out}")
    return 0


def _bench_sim(args: argparse.Namespace) -> int:
    from backend.benchmarks.sim_bench import run_sim_bench

    report = run_sim_bench(_scenario(args), load_settings(args.config), args.episodes, quiet=args.json)
    print(json.dumps(report) if args.json else json.dumps(report, indent=2))
    return 0


def _virtual_pepper(args: argparse.Namespace) -> int:
    import dataclasses

    from robot_adapters.sim.scenario import generate_world

    try:
        from robot_adapters.virtual_naoqi.server import main
    except ImportError as error:
        print(f"pepper-grasp: the virtual Pepper needs libqi: pip install -e '.[pepper]' ({error})", file=sys.stderr)
        return 2
    world = generate_world(_scenario(args), args.trial)
    if args.robot_start is not None:
        world = dataclasses.replace(world, robot_start=tuple(args.robot_start))
    return main(args.listen, world, load_settings(args.config))


def _bench_naoqi(args: argparse.Namespace) -> int:
    try:
        import qi  # noqa: F401
    except ImportError:
        print("pepper-grasp: the NAOqi benchmark needs libqi: pip install -e '.[pepper]'", file=sys.stderr)
        return 2
    from backend.benchmarks.naoqi_bench import run_naoqi_bench

    report = run_naoqi_bench(load_settings(args.config))
    print(json.dumps(report) if args.json else json.dumps(report, indent=2))
    return 0


def _bench_perception(args: argparse.Namespace) -> int:
    from backend.benchmarks.perception_bench import run_perception_bench
    from robot_adapters.sim.scenario import load_scenario

    spec = load_scenario(args.scenarios)
    plot = Path(args.plot) if args.plot else None
    report = run_perception_bench(spec, load_settings(args.config), args.scenes, quiet=args.json, plot=plot)
    print(json.dumps(report) if args.json else json.dumps(report, indent=2))
    return 0


def _models(args: argparse.Namespace) -> int:
    from models.registry import MODELS, cache_path, fetch, is_cached

    if args.action == "list":
        for spec in MODELS.values():
            where = cache_path(spec) if is_cached(spec) else "not fetched"
            size_mb = spec.size_bytes / 1e6
            print(f"{spec.name:<12} {spec.kind:<9} {size_mb:6.1f} MB  {spec.licence:<11} {where}")
            print(f"{'':<12} {spec.description}")
        return 0
    if not args.name:
        print("pepper-grasp: models fetch needs a model name (see `pepper-grasp models list`)", file=sys.stderr)
        return 2
    print(fetch(args.name, progress=True))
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

    sim_bench = benches.add_parser("sim", help="render time, physics rate and scripted ground-truth grasps")
    sim_bench.add_argument("--scenario", help="scenario spec (JSON); default: the built-in one")
    sim_bench.add_argument("--seed", type=int, help="override the scenario's seed")
    sim_bench.add_argument("--episodes", type=int, default=50, help="scripted grasp episodes (default 50)")
    sim_bench.add_argument("--json", action="store_true", help="print one JSON object")
    sim_bench.set_defaults(run=_bench_sim)

    naoqi = benches.add_parser("naoqi", help="image and call latency, watchdog stop, against a virtual Pepper")
    naoqi.add_argument("--json", action="store_true", help="print one JSON object")
    naoqi.set_defaults(run=_bench_naoqi)

    perception = benches.add_parser("perception", help="detection and depth by camera and distance band")
    perception.add_argument("--scenarios", help="scenario spec (JSON); default: the built-in one")
    perception.add_argument("--scenes", type=int, default=12, help="scenes per camera and band (default 12)")
    perception.add_argument("--plot", metavar="OUT.png", help="also draw depth RMSE against distance")
    perception.add_argument("--json", action="store_true", help="print one JSON object")
    perception.set_defaults(run=_bench_perception)

    sim = commands.add_parser("sim", help="generate a simulated world and look at it")
    sim.add_argument("--scenario", help="scenario spec (JSON); default: the built-in one")
    sim.add_argument("--seed", type=int, help="override the scenario's seed")
    sim.add_argument("--trial", type=int, default=0, help="which world of the scenario (default 0)")
    sim.add_argument("--snapshot", required=True, metavar="OUT.png", help="write both cameras and an overview")
    sim.set_defaults(run=_sim)

    models = commands.add_parser("models", help="the model manifest, and fetching weights into the cache")
    models.add_argument("action", choices=("list", "fetch"))
    models.add_argument("name", nargs="?", help="model to fetch (see `models list`)")
    models.set_defaults(run=_models)

    virtual = commands.add_parser("virtual-pepper", help="serve a simulated Pepper as a NAOqi endpoint (libqi)")
    virtual.add_argument(
        "--listen",
        default="tcp://127.0.0.1:9559",
        help="tcp://HOST:PORT (NAOqi 2.5) or tcps://HOST:PORT (2.9, TLS in front); port 0 picks one",
    )
    virtual.add_argument("--scenario", help="scenario spec (JSON); default: the built-in one")
    virtual.add_argument("--seed", type=int, help="override the scenario's seed")
    virtual.add_argument("--trial", type=int, default=0, help="which world of the scenario (default 0)")
    virtual.add_argument(
        "--robot-start",
        type=float,
        nargs=3,
        metavar=("X", "Y", "YAW"),
        help="put the robot here in the room instead of the scenario's start",
    )
    virtual.set_defaults(run=_virtual_pepper)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "targets", 1) < 1:
        print("pepper-grasp: --targets must be at least 1", file=sys.stderr)
        return 2
    # Bad input (a settings file with a typo, a scenario with impossible ranges, a missing file) ends with
    # its message and exit code 2, not a traceback.
    try:
        return args.run(args)
    except (PepperGraspError, pydantic.ValidationError, OSError) as error:
        print(f"pepper-grasp: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
