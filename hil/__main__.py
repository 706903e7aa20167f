"""``python -m hil``: run a scenario, fly the vehicle from ground stations, list scenarios.

    python -m hil run SCENARIO.toml [--out DIR] [--realtime [--gcs URL ...]] [--quiet]
        [--can CONFIG] [--can-interface IF] [--can-channel CH]
        [--rerun | --rerun-connect URL | --rerun-save FILE.rrd]
    python -m hil sitl [SCENARIO.toml] [--gcs URL ...] [--out DIR] [--quiet] [CAN options]
    python -m hil list [--dir DIR]

Without a CAN option the runner starts its embedded hub; ``--can`` (a TOML file)
and ``--can-interface``/``--can-channel`` (applied over the file) name a bus
that is already there instead. ``--gcs`` (hil.gcs_endpoints): udpout:, udpin: or
tcpin:127.0.0.1:PORT. SIGINT, SIGTERM and SIGHUP stop a run in order (plant
first, logs closed, summary.json marked ``interrupted``); the exit code is then
128 + the signal's number. Errors of configuration or set-up: one line, exit 1.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from hil import lifecycle
from hil.can_transport import CanConfig, add_can_arguments, can_config_from_args
from hil.config import ConfigError, from_mapping, load_toml
from hil.gcs_endpoints import DEFAULT_GCS_URL as DEFAULT_GCS
from hil.lifecycle import Interrupted, LockError, StopSignals
from hil.mavlink import LinkConfigError
from hil.progress import Progress
from hil.runner import RunnerError, Tap, print_summary, run_scenario
from hil.scenario import load_scenario
from hil.sitl import (
    DEFAULT_SCENARIO,
    SCENARIOS,
    gcs_endpoints,
    list_scenarios,
    print_scenarios,
    sitl_endpoints,
)


def _tap(args: argparse.Namespace) -> Tap | None:
    """The live rerun tap the options ask for (rerun is imported only then)."""
    if not (args.rerun or args.rerun_connect or args.rerun_save):
        return None
    from tools.live import LiveSinkError, LiveTap, RerunNotAnsweringError, open_stream

    try:
        if args.rerun_save:
            rec = open_stream("save", args.rerun_save)
        elif args.rerun_connect:
            rec = open_stream("connect", args.rerun_connect)
        else:
            rec = open_stream("spawn")
    except RerunNotAnsweringError as exc:
        print(f"hil: warning: {exc}; running without the live view", file=sys.stderr)
        return None
    except LiveSinkError as exc:
        raise ConfigError(f"rerun: {exc}") from exc
    return LiveTap(rec)


def _can_config(args: argparse.Namespace) -> CanConfig | None:
    """The bus ``--can`` and ``--can-interface``/``--can-channel`` name; None: the embedded hub."""
    from_file = from_mapping(CanConfig, load_toml(args.can), "can") if args.can else None
    try:
        return can_config_from_args(args, from_file)
    except ValueError as exc:
        raise ConfigError(f"--can-interface/--can-channel: {exc}") from exc


def _add_run_options(parser: argparse.ArgumentParser, gcs_help: str) -> None:
    """The options ``run`` and ``sitl`` share."""
    parser.add_argument("--out", type=Path, help="output directory (default out/<scenario name>)")
    parser.add_argument(
        "--gcs",
        action="append",
        metavar="URL",
        help=gcs_help + " (repeatable): udpout:127.0.0.1:PORT (the vehicle sends there), "
        "udpin:127.0.0.1:PORT (it listens), tcpin:127.0.0.1:PORT (TCP server)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress display")
    parser.add_argument(
        "--can",
        type=Path,
        metavar="CONFIG",
        help="TOML file with the CAN bus to use (interface, channel), e.g. socketcan on "
        "vcan0; default: the embedded UDP CAN hub on 127.0.0.1",
    )
    add_can_arguments(parser)
    live = parser.add_mutually_exclusive_group()
    live.add_argument(
        "--rerun", action="store_true", help="stream the run live to a spawned rerun viewer"
    )
    live.add_argument(
        "--rerun-connect",
        metavar="URL",
        help="stream the run live to a rerun viewer or server on this machine, "
        "e.g. rerun+http://127.0.0.1:9876/proxy (loopback only)",
    )
    live.add_argument(
        "--rerun-save", type=Path, metavar="FILE.rrd", help="record the run live to an .rrd"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m hil",
        description="Run the autopilot against the plant simulator as separate processes.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run one scenario")
    run.add_argument("scenario", type=Path, help="scenario TOML file (see python -m hil list)")
    run.add_argument("--realtime", action="store_true", help="run in real time instead of lockstep")
    _add_run_options(run, "with --realtime: a ground station that sees the vehicle too")
    run.add_argument(
        "--log-start-usec",
        type=int,
        metavar="US",
        help="lockstep: stamp the logs at this start (us since the Unix epoch) plus the "
        "simulated time, to repeat a run byte for byte (refused with --realtime); default: the "
        "wall clock at the start",
    )
    sitl = sub.add_parser(
        "sitl", help="fly the vehicle live from ground stations, in real time, until stopped"
    )
    sitl.add_argument(
        "scenario",
        type=Path,
        nargs="?",
        default=DEFAULT_SCENARIO,
        help="scenario TOML file: sea, faults, vehicle (default scenarios/sitl.toml: "
        "disarmed in MANUAL)",
    )
    _add_run_options(sitl, "a ground station that sees the vehicle (default " + DEFAULT_GCS + ")")
    listing = sub.add_parser("list", help="list the scenarios with their descriptions")
    listing.add_argument("--dir", type=Path, default=SCENARIOS, help="folder of scenario files")
    return parser


def _run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    sitl = args.command == "sitl"
    urls = sitl_endpoints(args.gcs) if sitl else gcs_endpoints(args.gcs)
    can = _can_config(args)
    out = args.out or Path("out") / (f"sitl_{scenario.name}" if sitl else scenario.name)
    tap = _tap(args)
    if sitl:
        where = ", ".join(map(str, urls))
        print(f"hil sitl: {scenario.name}: the vehicle is at {where}; stop with Ctrl-C", flush=True)
    progress = Progress(None if sitl else scenario.run.duration_s, quiet=args.quiet)
    outcome = run_scenario(
        scenario,
        out,
        realtime=sitl or args.realtime,
        can=can,
        tap=tap,
        gcs_urls=urls,
        until_stopped=sitl,
        progress=progress,
        log_start_usec=None if sitl else args.log_start_usec,
    )
    print_summary(outcome.summary)
    print(f"logs and summary.json in {out}/")
    if outcome.interrupted is not None:
        name = signal.Signals(outcome.interrupted).name
        print(f"hil: stopped by {name}; processes stopped, logs closed", file=sys.stderr)
        return 128 + outcome.interrupted
    return 0 if outcome.ok else 1


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "list":
        print_scenarios(list_scenarios(args.dir))
        return 0
    with StopSignals() as signals:
        lifecycle.active = signals
        try:
            return _run(args)
        except (ConfigError, RunnerError, LockError, LinkConfigError) as exc:
            print(f"hil: error: {exc}", file=sys.stderr)
            return 1
        except Interrupted as exc:  # before the processes started, or after they stopped
            print(f"hil: stopped by {signal.Signals(exc.signum).name}", file=sys.stderr)
            return 128 + exc.signum
        finally:
            lifecycle.active = None


if __name__ == "__main__":
    sys.exit(main())
