"""``python -m plant_sim``: the plant-simulator process (see plant_sim.runtime).

Prints one line ``READY {json}`` on stdout once its CAN bus and sensor link
are open; logs go to stderr. SIGINT and SIGTERM end the run cleanly (tlogs and
status file complete, exit 0), as does the death of the runner that started it
(``hil.lifecycle``). Exit codes: 0 the run ended (duration or
stop), 1 a fatal error (one-line reason on stderr), 2 bad command line,
3 the autopilot did not answer a lockstep tick in time.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from typing import Any, Final

from hil.can_transport import add_can_arguments, can_config_from_args
from hil.config import load_toml
from hil.lifecycle import die_with_parent
from plant_sim.runtime import (
    Outcome,
    PlantProcess,
    PlantProcessConfig,
    load_plant_process_config,
)

EXIT_OK: Final = 0
EXIT_ERROR: Final = 1
EXIT_NOT_ANSWERING: Final = 3

_log = logging.getLogger("plant_sim")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m plant_sim",
        description=(
            "Submarine plant simulator for hardware-in-the-loop runs: servo and pump nodes "
            "on CAN, sensors as MAVLink over UDP, ground truth to a .tlog."
        ),
    )
    parser.add_argument("--config", metavar="FILE", help="TOML configuration (default: built-in)")
    parser.add_argument(
        "--duration", type=float, metavar="S", help="simulation time to run, s (default: config)"
    )
    parser.add_argument(
        "--realtime", action="store_true", help="run on the wall clock instead of in lockstep"
    )
    add_can_arguments(parser)
    parser.add_argument(
        "--sensor-port", type=int, metavar="N", help="UDP port of the autopilot's sensor link"
    )
    parser.add_argument("--truth-tlog", metavar="P", help="ground-truth .tlog to write")
    parser.add_argument("--sensor-tlog", metavar="P", help="sensor-link .tlog to write")
    parser.add_argument("--status", metavar="P", help="JSON status file written at exit")
    return parser


def config_from_args(args: argparse.Namespace) -> PlantProcessConfig:
    """The configuration file (or the defaults) with the command line's overrides."""
    cfg = load_plant_process_config(load_toml(args.config) if args.config else None)
    top: dict[str, Any] = {"can": can_config_from_args(args, cfg.can)}
    if args.duration is not None:
        top["duration_s"] = args.duration
    if args.realtime:
        top["clock"] = "realtime"
    for option, name in (
        ("truth_tlog", "truth_tlog"),
        ("sensor_tlog", "sensor_tlog"),
        ("status", "status_path"),
    ):
        if getattr(args, option) is not None:
            top[name] = getattr(args, option)
    if args.sensor_port is not None:
        top["sensor_link"] = dataclasses.replace(cfg.sensor_link, port=args.sensor_port)
    return dataclasses.replace(cfg, **top)


def _report(exc: BaseException) -> int:
    """The one-line reason of a fatal error on stderr; returns EXIT_ERROR."""
    reason = " ".join(f"{type(exc).__name__}: {exc}".split())
    print(f"plant_sim: error: {reason}", file=sys.stderr, flush=True)
    return EXIT_ERROR


def _run(process: PlantProcess, stop: threading.Event) -> int:
    print(f"READY {json.dumps(process.ready_info())}", flush=True)
    result = process.run(stop)
    if result.ok:
        return EXIT_OK
    print(f"plant_sim: {result.message}", file=sys.stderr, flush=True)
    return EXIT_NOT_ANSWERING if result.outcome is Outcome.NOT_ANSWERING else EXIT_ERROR


def main(argv: Sequence[str] | None = None) -> int:
    die_with_parent()
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        stream=sys.stderr, level=logging.INFO, format="plant_sim %(levelname)s: %(message)s"
    )
    stop = threading.Event()

    def _on_signal(_signum: int, _frame: object) -> None:
        stop.set()

    # Before anything is opened, so a signal during start-up also ends cleanly.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _on_signal)
    try:
        process = PlantProcess(config_from_args(args))
    except Exception as exc:
        return _report(exc)
    code = EXIT_ERROR
    try:
        code = _run(process, stop)
    except Exception as exc:  # a bug, not traffic: report it in one line and fail
        _log.debug("run failed", exc_info=True)
        code = _report(exc)
    finally:
        try:
            process.close()
        except OSError as exc:  # a status file that cannot be written fails the run
            code = _report(exc)
    return code


if __name__ == "__main__":
    sys.exit(main())
