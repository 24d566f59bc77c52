"""The `pepper-grasp` command line."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import pydantic

from backend.cli.calibrate import add_calibrate_parser
from backend.cli.perceive import add_perceive_parser
from backend.config import load_settings
from backend.errors import PepperGraspError

# The robot's password is never an argument: every user of the machine can read a process's arguments.
PASSWORD_HELP = (
    "for tcps:// robots (NAOqi 2.9): a file (mode 600) whose first line is the password; "
    "else $PEPPER_GRASP_ROBOT_PASSWORD, else a prompt"
)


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

    from backend.robot_password import robot_password
    from robot_adapters.sim.scenario import generate_world

    try:
        from robot_adapters.virtual_naoqi.server import main
    except ImportError as error:
        print(f"pepper-grasp: the virtual Pepper needs libqi: pip install -e '.[pepper]' ({error})", file=sys.stderr)
        return 2
    password = robot_password(args.listen, args.password_file)  # tcps only: the one it will accept
    world = generate_world(_scenario(args), args.trial)
    if args.robot_start is not None:
        world = dataclasses.replace(world, robot_start=tuple(args.robot_start))
    from robot_adapters.virtual_naoqi.conditions import parse_faults

    faults = parse_faults(args.faults)
    settings = load_settings(args.config)
    if args.image_delay_ms is not None:  # the pipeline's fixed delay; each image's bytes over the link come on top
        sim = settings.sim.model_validate({**settings.sim.model_dump(), "camera_latency_s": args.image_delay_ms / 1000})
        settings = settings.model_copy(update={"sim": sim})
    return main(args.listen, world, settings, password, args.owner_on_stdin, faults)


def _image_delay_ms(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of milliseconds: {text!r}") from None
    if not 0.0 <= value <= 1000.0:  # finite too: NaN fails the comparison
        raise argparse.ArgumentTypeError(f"must be within 0..1000 ms, got {text}")
    return value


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


def _bench_labels(args: argparse.Namespace) -> int:
    from backend.benchmarks.label_bench import run_label_bench

    names = tuple(n.strip() for n in args.names.split(",") if n.strip()) if args.names else None
    report = run_label_bench(_scenario(args), load_settings(args.config), args.scenes, names, quiet=args.json)
    print(json.dumps(report) if args.json else json.dumps(report, indent=2))
    return 0


def _bench_click(args: argparse.Namespace) -> int:
    from backend.benchmarks.click_bench import run_click_bench

    report = run_click_bench(_scenario(args), load_settings(args.config), args.scenes, quiet=args.json)
    print(json.dumps(report) if args.json else json.dumps(report, indent=2))
    return 0


def _models(args: argparse.Namespace) -> int:
    from models.registry import MODELS, cache_path, fetch, is_cached

    if args.action == "list":
        for spec in MODELS.values():
            where = cache_path(spec) if is_cached(spec) else "not fetched"
            size_mb = (spec.size_bytes + sum(size for _, _, size in spec.companions)) / 1e6
            print(f"{spec.name:<12} {spec.kind:<9} {size_mb:6.1f} MB  {spec.licence:<11} {where}")
            print(f"{'':<12} {spec.description}")
        return 0
    if not args.name:
        print("pepper-grasp: models fetch needs a model name (see `pepper-grasp models list`)", file=sys.stderr)
        return 2
    print(fetch(args.name, progress=True))
    return 0


def _store(args: argparse.Namespace):
    from backend.sessions.store import SessionStore

    return SessionStore(Path(args.store) if getattr(args, "store", None) else None)


def _bench_grasp(args: argparse.Namespace) -> int:
    from backend.benchmarks.grasp_bench import parse_targets, run_grasp_bench
    from robot_adapters.sim.scenario import load_scenario

    spec = load_scenario(args.scenarios)
    if args.seed is not None:
        spec = spec.model_copy(update={"seed": args.seed})
    if args.trials < 1:
        print("pepper-grasp: --trials must be at least 1", file=sys.stderr)
        return 2
    if args.robot == "virtual" and args.perception != "embedded":
        print("pepper-grasp: --robot virtual runs the embedded perception only", file=sys.stderr)
        return 2
    if args.robot == "virtual" and args.click:
        print("pepper-grasp: --click runs on the simulator (--robot sim)", file=sys.stderr)
        return 2
    try:
        targets = parse_targets(args.targets) if args.targets else None
    except ValueError as error:
        print(f"pepper-grasp: {error}", file=sys.stderr)
        return 2
    store = _store(args) if args.store else None
    report = run_grasp_bench(
        spec,
        args.trials,
        load_settings(args.config),
        args.perception,
        quiet=args.json,
        report=Path(args.report) if args.report else None,
        store=store,
        robot=args.robot,
        cameras=args.cameras,
        targets=targets,
        click=args.click,
    )
    print(json.dumps(report) if args.json else json.dumps(report, indent=2))
    return 0


def _bench_serve(args: argparse.Namespace) -> int:
    from backend.benchmarks.serve_bench import run_serve_bench

    report = run_serve_bench(load_settings(args.config))
    print(json.dumps(report) if args.json else json.dumps(report, indent=2))
    return 0


def _run(args: argparse.Namespace) -> int:
    from backend.cli.operator_console import run_from_console

    settings = load_settings(args.config)
    named = {"target_label": args.target, "target_text": args.text}
    named = {key: value for key, value in named.items() if value is not None}
    if named:  # the session spells the class as the detector does, or refuses it naming the classes
        perception = type(settings.perception).model_validate({**settings.perception.model_dump(), **named})
        settings = settings.model_copy(update={"perception": perception})
    return run_from_console(args, settings, _store(args))


def _with_bus(settings, args: argparse.Namespace):
    """`--robot-id`, `--bus-connect`, `--foxglove` over the settings' `[app]`."""
    update: dict = {}
    if getattr(args, "robot_id", None):
        update["robot_id"] = args.robot_id
    if getattr(args, "bus_connect", None):
        update["bus_connect"] = tuple(args.bus_connect)
    if getattr(args, "foxglove", False):
        update["foxglove_enabled"] = True
    if not update:
        return settings
    app = type(settings.app).model_validate({**settings.app.model_dump(), **update})
    return settings.model_copy(update={"app": app})


def _serve(args: argparse.Namespace) -> int:
    from backend.robot_password import robot_password
    from backend.served_app import serve

    settings = _with_bus(load_settings(args.config), args)
    host = args.host or settings.app.host
    port = settings.app.port if args.port is None else args.port
    password = robot_password(args.robot, args.password_file)
    return serve(settings, args.robot, host, port, args.scenario, args.trial, _store(args), password)


def _router(args: argparse.Namespace) -> int:
    from backend.fleet.router import run_router

    settings = load_settings(args.config)
    update = {k: v for k, v in (("listen", tuple(args.listen or ())), ("users_path", args.users)) if v}
    if update:
        router = type(settings.router).model_validate({**settings.router.model_dump(), **update})
        settings = settings.model_copy(update={"router": router})
    return run_router(settings)


def _console(args: argparse.Namespace) -> int:
    from backend.fleet.console_app import serve_console

    settings = _with_bus(load_settings(args.config), args)
    host = args.host or settings.app.host
    port = settings.app.port if args.port is None else args.port
    return serve_console(settings, host, port)


def _doctor(args: argparse.Namespace) -> int:
    from backend.cli.doctor import run_doctor_command

    return run_doctor_command(args)


def _sessions(args: argparse.Namespace) -> int:
    from backend.cli.sessions import run_sessions

    return run_sessions(args)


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

    labels = benches.add_parser("labels", help="drug names read off cartons at 0.4-0.8 m; the named one picked")
    labels.add_argument("--scenario", help="scenario spec (JSON); default: the built-in one, with look-alike cartons")
    labels.add_argument("--seed", type=int, help="override the scenario's seed")
    labels.add_argument("--scenes", type=int, default=40, help="scenes (default 40)")
    labels.add_argument("--names", metavar="A,B,...", help="the names printed on the cartons instead of the scenario's")
    labels.add_argument("--json", action="store_true", help="print one JSON object")
    labels.set_defaults(run=_bench_labels)

    click = benches.add_parser("click", help="objects cut out under a click, with no class, against the truth")
    click.add_argument("--scenario", help="scenario spec (JSON); default: the built-in one, with cartons added")
    click.add_argument("--seed", type=int, help="override the scenario's seed")
    click.add_argument("--scenes", type=int, default=30, help="scenes (default 30)")
    click.add_argument("--json", action="store_true", help="print one JSON object")
    click.set_defaults(run=_bench_click)

    grasp = benches.add_parser("grasp", help="autonomous grasp sessions on seeded simulated worlds")
    grasp.add_argument("--trials", type=int, default=20, help="sessions, one world each (default 20)")
    grasp.add_argument("--seed", type=int, help="override the scenario's seed")
    grasp.add_argument("--scenarios", help="scenario spec (JSON); default: the built-in one")
    grasp.add_argument(
        "--perception",
        choices=("embedded", "oracle", "oracle-boxes", "oracle-depth"),
        default="embedded",
        help="embedded: the configured detector and depth (default); oracle: the simulator's truth",
    )
    grasp.add_argument(
        "--robot",
        choices=("sim", "virtual"),
        default="sim",
        help="sim: the simulator driven directly (default); virtual: through the NAOqi adapter and libqi to a "
        "virtual Pepper process, in real time",
    )
    grasp.add_argument(
        "--targets",
        metavar="KIND[,KIND...]",
        help="what the worlds' targets are, one kind drawn per trial: bottle, can, cup, carton (default: the "
        "scenario's, bottles); each session asks for its kind's class, a carton also for the name printed on it",
    )
    grasp.add_argument(
        "--click",
        action="store_true",
        help="give each target as an operator gives one no class covers: the robot turned to it, then a click "
        "on it in the top camera's image",
    )
    grasp.add_argument("--report", metavar="OUT.html", help="also write an HTML report with a PNG beside it")
    grasp.add_argument("--store", metavar="DIR", help="keep every session in this session store")
    grasp.add_argument("--json", action="store_true", help="print one JSON object")
    grasp.add_argument(
        "--cameras",
        choices=("uncalibrated", "calibrated"),
        default="uncalibrated",
        help="uncalibrated (default): the datasheet's cameras; calibrated: calibrate each trial's robot first",
    )
    grasp.set_defaults(run=_bench_grasp)

    serve_bench = benches.add_parser(
        "serve", help="the app under load: browser frame rate, API latency with 20 watchers, bus, e-stop"
    )
    serve_bench.add_argument("--json", action="store_true", help="print one JSON object")
    serve_bench.set_defaults(run=_bench_serve)

    # No abbreviations: `--password SECRET` must fail, not be taken for --password-file.
    run = commands.add_parser("run", help="one grasp session, with a progress line per phase", allow_abbrev=False)
    run.add_argument("--robot", default="sim", help="sim (default) or a NAOqi URL: tcp://IP:9559, tcps://IP:9503")
    run.add_argument("--scenario", help="scenario spec (JSON) for --robot sim; default: the built-in one")
    run.add_argument("--seed", type=int, help="override the scenario's seed")
    run.add_argument("--trial", type=int, default=0, help="which world of the scenario (default 0)")
    run.add_argument("--step", action="store_true", help="step through: press Enter before each phase")
    run.add_argument("--perception", choices=("embedded", "oracle", "oracle-boxes", "oracle-depth"), default="embedded")
    run.add_argument("--store", metavar="DIR", help="session store folder (default: the user cache)")
    run.add_argument("--password-file", metavar="FILE", help=PASSWORD_HELP)
    run.add_argument("--wake", action="store_true", help="wake the robot first; it stands up")
    run.add_argument(
        "--target",
        metavar="NAME",
        help="the class to fetch, from the detector's label map (any case; default [perception] target_label)",
    )
    run.add_argument(
        "--text",
        metavar="TEXT",
        help='the text printed on it ("Ibuprofen"), read on the close looks (default [perception] target_text)',
    )
    run.set_defaults(run=_run)

    serve = commands.add_parser(
        "serve", help="the operator's app: API, pages, 3D view and state bus", allow_abbrev=False
    )
    serve.add_argument(
        "--robot", default="sim", help="sim (default), virtual (a NAOqi endpoint on loopback), or tcp(s)://IP:PORT"
    )
    serve.add_argument("--host", help="address to listen on (default [app] host: 127.0.0.1)")
    serve.add_argument("--port", type=int, help="port (default [app] port: 8000)")
    serve.add_argument("--scenario", help="scenario spec (JSON) for the simulated robot")
    serve.add_argument("--trial", type=int, default=0, help="which world of the scenario (default 0)")
    serve.add_argument("--store", metavar="DIR", help="session store folder (default: the user cache)")
    serve.add_argument("--password-file", metavar="FILE", help=PASSWORD_HELP)
    serve.add_argument("--robot-id", help="this robot's name on the bus (default [app] robot_id: pepper)")
    serve.add_argument(
        "--bus-connect",
        action="append",
        metavar="ENDPOINT",
        help="join a router (pepper-grasp router), e.g. tls/HOST:7447; repeatable (default [app] bus_connect)",
    )
    serve.add_argument(
        "--foxglove", action="store_true", help="also serve the live streams to Foxglove (WebSocket, read-only)"
    )
    serve.set_defaults(run=_serve)

    router = commands.add_parser(
        "router", help="a zenoh router joining robots and consoles on several hosts", allow_abbrev=False
    )
    router.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="e.g. tls/0.0.0.0:7447; repeatable ([router] listen)"
    )
    router.add_argument("--users", metavar="FILE", help="user:password lines, mode 600 ([router] users_path)")
    router.set_defaults(run=_router)

    console = commands.add_parser(
        "console", help="the operator's pages for the robots a router joins (no robot here)", allow_abbrev=False
    )
    console.add_argument("--host", help="address to listen on (default [app] host: 127.0.0.1)")
    console.add_argument("--port", type=int, help="port (default [app] port: 8000)")
    console.add_argument("--bus-connect", action="append", metavar="ENDPOINT", help="the router, e.g. tls/HOST:7447")
    console.set_defaults(run=_console)

    from backend.cli.sessions import add_sessions_parser

    add_sessions_parser(commands).set_defaults(run=_sessions)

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

    virtual = commands.add_parser(
        "virtual-pepper", help="serve a simulated Pepper as a NAOqi endpoint (libqi)", allow_abbrev=False
    )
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
    virtual.add_argument(
        "--password-file",
        metavar="FILE",
        help="for tcps://: a file (mode 600) whose first line is the password clients must give; "
        "else $PEPPER_GRASP_ROBOT_PASSWORD, else a prompt",
    )
    virtual.add_argument(
        "--owner-on-stdin",
        action="store_true",
        help="listen to its owner on stdin, one JSON reply per line on stdout: 'judge' (the grasp's outcome by the "
        "simulator's truth), and what a person does to a robot (robot_adapters/virtual_naoqi/owner_channel.py)",
    )
    virtual.add_argument(
        "--faults",
        metavar="LIST",
        help="start it in states a real robot can be found in, comma-separated: hatch_open, low_battery, "
        "autonomous_life, stale_subscribers (see `pepper-grasp doctor`)",
    )
    virtual.add_argument(
        "--image-delay-ms",
        type=_image_delay_ms,
        metavar="N",
        help="hand each image out N ms after its capture (0-1000; default [sim] camera_latency_s), plus its bytes' "
        "time over the link ([sim] image_link_mbit_s)",
    )
    virtual.set_defaults(run=_virtual_pepper)

    doctor = commands.add_parser(
        "doctor", help="a robot's first-day checklist, moving nothing (exit status 1 when an item fails)"
    )
    doctor.add_argument("--robot", required=True, help="tcp://IP:9559 (NAOqi 2.5) or tcps://IP:9503 (2.9)")
    doctor.add_argument("--password-file", metavar="FILE", help=PASSWORD_HELP)
    doctor.add_argument("--json", action="store_true", help="print one JSON object")
    doctor.set_defaults(run=_doctor)

    add_calibrate_parser(commands, PASSWORD_HELP)
    add_perceive_parser(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if isinstance(getattr(args, "targets", None), int) and args.targets < 1:  # bench ik's count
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
