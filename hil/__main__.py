"""``python -m hil run SCENARIO.toml [--out DIR] [--realtime] [--can CONFIG]
[--can-interface IF] [--can-channel CH] [--rerun | --rerun-connect URL | --rerun-save FILE.rrd]``.

Without a CAN option the runner starts its embedded hub; ``--can`` (a TOML file)
and ``--can-interface``/``--can-channel`` (applied over the file) name a bus
that is already there instead."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.can_transport import CanConfig, add_can_arguments, can_config_from_args
from hil.config import ConfigError, from_mapping, load_toml
from hil.runner import RunnerError, Tap, print_summary, run_scenario
from hil.scenario import load_scenario


def _tap(args: argparse.Namespace) -> Tap | None:
    """The live rerun tap the options ask for (rerun is imported only then)."""
    if not (args.rerun or args.rerun_connect or args.rerun_save):
        return None
    from tools.live import LiveSinkError, LiveTap, open_stream

    try:
        if args.rerun_save:
            rec = open_stream("save", args.rerun_save)
        elif args.rerun_connect:
            rec = open_stream("connect", args.rerun_connect)
        else:
            rec = open_stream("spawn")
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m hil",
        description="Run the autopilot against the plant simulator as separate processes.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run one scenario")
    run.add_argument("scenario", type=Path, help="scenario TOML file (see scenarios/)")
    run.add_argument("--out", type=Path, help="output directory (default out/<scenario name>)")
    run.add_argument("--realtime", action="store_true", help="run in real time instead of lockstep")
    run.add_argument(
        "--can",
        type=Path,
        metavar="CONFIG",
        help="TOML file with the CAN bus to use (interface, channel), e.g. socketcan on "
        "vcan0; default: the embedded UDP CAN hub on 127.0.0.1",
    )
    run.add_argument(
        "--log-start-usec",
        type=int,
        metavar="US",
        help="lockstep: stamp the logs at this start (us since the Unix epoch) plus the "
        "simulated time, to repeat a run byte for byte; default: the wall clock at the start",
    )
    add_can_arguments(run)
    live = run.add_mutually_exclusive_group()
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
    args = parser.parse_args(argv)
    try:
        scenario = load_scenario(args.scenario)
        can = _can_config(args)
        out = args.out or Path("out") / scenario.name
        tap = _tap(args)
        outcome = run_scenario(
            scenario,
            out,
            realtime=args.realtime,
            can=can,
            tap=tap,
            log_start_usec=args.log_start_usec,
        )
    except (ConfigError, RunnerError) as exc:
        print(f"hil: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("hil: interrupted; processes stopped, logs closed", file=sys.stderr)
        return 130
    print_summary(outcome.summary)
    print(f"logs and summary.json in {out}/")
    return 0 if outcome.ok else 1


if __name__ == "__main__":
    sys.exit(main())
