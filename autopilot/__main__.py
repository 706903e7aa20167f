"""``python -m autopilot``: the autopilot process (see autopilot.runtime).

Prints one ``READY {json}`` line on stdout once its sockets are bound and the CAN
bus is joined (``sensor_port`` is the port really bound, so ``--sensor-port 0``
works); everything else goes to stderr. SIGINT and SIGTERM stop it cleanly
(exit 0), and so does the death of the runner that started it (``hil.lifecycle``);
a configuration error exits 2, a failure to start or a fatal error
in the loop exits 1, each with a one-line reason on stderr.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import signal
import sys
from collections.abc import Sequence

import can

from autopilot.runtime import AutopilotProcessConfig, AutopilotRuntime, load_config
from hil.can_transport import CanTransportError, add_can_arguments, can_config_from_args
from hil.lifecycle import die_with_parent
from hil.mavlink import LinkConfigError

log = logging.getLogger("autopilot")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m autopilot",
        description="Submarine depth/pitch autopilot: control core on the vehicle CAN, "
        "sensor link (MAVLink HIL_SENSOR) and ground-station link (ArduSub conventions).",
    )
    parser.add_argument(
        "--config", metavar="FILE", help="TOML configuration (default: the embedded defaults)"
    )
    parser.add_argument(
        "--lockstep", action="store_true", help="tick on each HIL_SENSOR (simulation runs)"
    )
    add_can_arguments(parser)
    parser.add_argument(
        "--sensor-port", type=int, metavar="N", help="UDP port of the sensor link (0: any free)"
    )
    parser.add_argument("--gcs", metavar="HOST:PORT", help="ground station to send to")
    parser.add_argument("--gcs-tlog", metavar="PATH", help="write the GCS link as a .tlog")
    parser.add_argument("--sensor-tlog", metavar="PATH", help="write the sensor link as a .tlog")
    parser.add_argument("--status", metavar="PATH", help="write a JSON status file at exit")
    parser.add_argument(
        "--params", metavar="FILE", help="parameter file (NAME VALUE lines) applied at start"
    )
    parser.add_argument(
        "--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR")
    )
    return parser


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"--gcs must be HOST:PORT, got {text!r}")
    return host, int(port)


def apply_overrides(
    config: AutopilotProcessConfig, args: argparse.Namespace
) -> AutopilotProcessConfig:
    """The configuration with the command line's overrides (validated as the file is)."""
    changes: dict[str, object] = {"can": can_config_from_args(args, config.can)}
    if args.lockstep:
        changes["clock"] = "lockstep"
    if args.sensor_port is not None:
        changes["sensor_link"] = dataclasses.replace(config.sensor_link, port=args.sensor_port)
    if args.gcs is not None:
        host, port = _host_port(args.gcs)
        changes["gcs_link"] = dataclasses.replace(config.gcs_link, host=host, port=port)
    for option, name in (
        ("gcs_tlog", "gcs_tlog"),
        ("sensor_tlog", "sensor_tlog"),
        ("status", "status_path"),
        ("params", "param_file"),
    ):
        if getattr(args, option) is not None:
            changes[name] = getattr(args, option)
    return dataclasses.replace(config, **changes)


def main(argv: Sequence[str] | None = None) -> int:
    die_with_parent()
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        stream=sys.stderr, level=args.log_level, format="autopilot %(levelname)s: %(message)s"
    )
    try:
        config = apply_overrides(load_config(args.config), args)
    except ValueError as exc:  # ConfigError, LinkConfigError and the dataclasses' checks
        print(f"autopilot: configuration error: {exc}", file=sys.stderr)
        return 2
    try:
        runtime = AutopilotRuntime(config)
    except (CanTransportError, LinkConfigError, can.CanError, OSError, ValueError) as exc:
        print(f"autopilot: cannot start: {exc}", file=sys.stderr)
        return 1
    with runtime:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda _sig, _frame: runtime.stop())
        print("READY " + json.dumps(runtime.ready_info()), flush=True)
        try:
            runtime.run()
        except Exception as exc:
            log.debug("fatal error", exc_info=True)
            print(f"autopilot: fatal: {type(exc).__name__}: {exc}", file=sys.stderr)
            return 1
    log.info("stopped after %d ticks", runtime.ticks)
    return 0


if __name__ == "__main__":
    sys.exit(main())
