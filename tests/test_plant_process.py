"""The plant-simulator process (plant_sim.runtime, ``python -m plant_sim``) on real transports.

Each run starts ``python -m plant_sim`` as a subprocess against a CAN hub and a
fake autopilot written here (it binds the sensor port, decodes HIL_SENSOR and
answers each with a PLANE_CMD), all on 127.0.0.1.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import selectors
import signal
import subprocess
import sys
import threading
import uuid
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import pytest

from hil import can_db
from hil.can_db import (
    BOW_STATUS,
    HEARTBEATS,
    PLANE_CMD,
    STERN_STATUS,
    TRIM_CMD,
    TRIM_STATUS,
    FrameEncoder,
)
from hil.can_transport import CanConfig, CanHub, open_bus
from hil.config import ConfigError
from hil.mavlink import MavEndpoint, UdpLinkConfig
from hil.sensor_link import SensorDecoder, decode_truth
from hil.tlog import read_tlog
from hil.units import deg_to_rad
from plant_sim.runtime import (
    PlantProcess,
    PlantProcessConfig,
    PlantProcessError,
    load_plant_process_config,
    substeps,
)
from plant_sim.sensors import sensor_preset

REPO = Path(__file__).resolve().parents[1]
#: Generous bound on how long one process may live; not a timing assertion.
WAIT_S = 30.0
RATE_HZ = 50.0
DT_US = 20_000
BOW_CMD_DEG, STERN_CMD_DEG = 10.0, -5.0


# --- the fake autopilot ------------------------------------------------------------------------


def _garbage(encoder: FrameEncoder) -> list[can.Message]:
    """Frames a confused node might put on the bus (``encoder``: a stranger's counters)."""
    bad_crc = encoder.encode(PLANE_CMD, _plane_values())
    bad_crc.data[-1] ^= 0xFF
    bad_trim = encoder.encode(TRIM_CMD, {"TankContentCmd": 50.0, "Mode": "POSITION"})
    bad_trim.data[-1] ^= 0x5A
    return [
        bad_crc,
        can.Message(arbitration_id=can_db.PLANE_CMD_ID, data=b"\x01\x02\x03", is_extended_id=False),
        can.Message(arbitration_id=0x123, data=bytes(range(8)), is_extended_id=False),
        can.Message(arbitration_id=0x18FF0000, data=b"\xff" * 8, is_extended_id=True),
        bad_trim,
    ]


def _plane_values() -> dict[str, float | str]:
    return {"BowAngleCmd": BOW_CMD_DEG, "SternAngleCmd": STERN_CMD_DEG, "Mode": "POSITION"}


class FakeAutopilot:
    """Binds a udpin sensor port; answers each HIL_SENSOR with one PLANE_CMD on the hub."""

    def __init__(
        self, can_config: CanConfig, *, answer: bool = True, garbage_at: int | None = None
    ) -> None:
        self.answer = answer
        self.garbage_at = garbage_at
        self.times: list[int] = []
        #: Frames received on CAN, by ID.
        self.frames: Counter[int] = Counter()
        self.samples_seen = threading.Condition()
        self._stop = threading.Event()
        self.link = MavEndpoint("udpin", "127.0.0.1", 0, 1, 1)
        self.bus = open_bus(can_config)
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return self.link.port

    def _drain_can(self, quiet_s: float = 0.0) -> None:
        """Count the frames received, until none came for ``quiet_s`` s."""
        while (frame := self.bus.recv(timeout=quiet_s)) is not None:
            self.frames[frame.arbitration_id] += 1

    def _serve(self) -> None:
        decoder, encoder, stranger = SensorDecoder(), FrameEncoder(), FrameEncoder()
        while not self._stop.is_set():
            msg = self.link.recv(0.05)
            self._drain_can()
            sample = None if msg is None else decoder.feed(msg)
            if sample is None:
                continue
            if len(self.times) == self.garbage_at:
                for frame in _garbage(stranger):
                    self.bus.send(frame)
            if self.answer:
                self.bus.send(encoder.encode(PLANE_CMD, _plane_values()))
            with self.samples_seen:
                self.times.append(sample.time_usec)
                self.samples_seen.notify_all()

    def wait_samples(self, n: int) -> bool:
        with self.samples_seen:
            return self.samples_seen.wait_for(lambda: len(self.times) >= n, timeout=WAIT_S)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=WAIT_S)
        self._drain_can(quiet_s=0.5)  # what the plant sent last, still crossing the hub
        self.bus.shutdown()
        self.link.close()


# --- running the plant -------------------------------------------------------------------------


@dataclass
class Run:
    returncode: int
    ready: dict[str, Any]
    stderr: str
    times: list[int]
    frames: Counter[int]
    truth: Path
    sensors: Path
    status: dict[str, Any]


def _write_config(path: Path, body: str) -> Path:
    path.write_text(body)
    return path


def _read_ready(proc: subprocess.Popen[str]) -> dict[str, Any]:
    assert proc.stdout is not None
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        if not sel.select(timeout=WAIT_S):
            raise AssertionError("plant_sim printed no READY line")
    line = proc.stdout.readline()
    assert line.startswith("READY "), f"unexpected first line {line!r}"
    return json.loads(line.removeprefix("READY "))


def _plant_command(config: Path, fake: FakeAutopilot, out: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "plant_sim",
        "--config",
        str(config),
        "--sensor-port",
        str(fake.port),
        "--truth-tlog",
        str(out / "truth.tlog"),
        "--sensor-tlog",
        str(out / "sensors.tlog"),
        "--status",
        str(out / "status.json"),
        *extra,
    ]


def run_plant(
    hub: CanHub,
    out: Path,
    config_body: str,
    *extra: str,
    answer: bool = True,
    garbage_at: int | None = None,
    stop_signal: signal.Signals | None = None,
    stop_after: int = 0,
) -> Run:
    """One plant process against a fake autopilot; ``stop_signal`` after ``stop_after`` ticks."""
    out.mkdir(parents=True, exist_ok=True)
    config = _write_config(out / "plant.toml", config_body)
    fake = FakeAutopilot(hub.config, answer=answer, garbage_at=garbage_at)
    proc = None
    try:
        proc = subprocess.Popen(
            _plant_command(config, fake, out, "--can-channel", hub.url, *extra),
            cwd=REPO,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        ready = _read_ready(proc)
        if stop_signal is not None:
            assert fake.wait_samples(stop_after), "the plant stopped ticking"
            proc.send_signal(stop_signal)
        _, stderr = proc.communicate(timeout=WAIT_S)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        fake.close()
    status_file = out / "status.json"
    status = json.loads(status_file.read_text()) if status_file.is_file() else {}
    return Run(
        proc.returncode,
        ready,
        stderr,
        list(fake.times),
        fake.frames,
        out / "truth.tlog",
        out / "sensors.tlog",
        status,
    )


#: The run's wall-clock start as a runner hands it over (fixed: byte-identical logs).
START_US = 1_766_000_000_000_000


def lockstep_config(hub: CanHub, duration_s: float | None = 2.0, timeout_s: float = 5.0) -> str:
    """The TOML of a run at RATE_HZ on ``hub`` (``duration_s`` None: until stopped)."""
    duration = "" if duration_s is None else f"duration_s = {duration_s}\n"
    return (
        f"rate_hz = {RATE_HZ}\n"
        f"lockstep_timeout_s = {timeout_s}\n"
        f"log_start_usec = {START_US}\n"
        f"{duration}"
        "[can]\n"
        f'interface = "{hub.config.interface}"\n'
        f'channel = "{hub.url}"\n'
        "[plant]\n"
        "initial_depth_ft = 30.0\n"
    )


def complete_messages(path: Path) -> list[Any]:
    """Every message of the tlog at ``path``, which must be whole (no damaged tail)."""
    reader = read_tlog(path)
    messages = reader.messages()
    assert not reader.truncated and reader.bad_records == 0, f"{path} is damaged"
    return messages


def hil_states(path: Path) -> list[Any]:
    return [m for m in complete_messages(path) if m.get_type() == "HIL_STATE_QUATERNION"]


@pytest.fixture(scope="module")
def hub() -> Iterator[CanHub]:
    started = CanHub()
    try:
        yield started.start()
    finally:
        started.close()


@pytest.fixture(scope="module")
def lockstep_run(hub: CanHub, tmp_path_factory: pytest.TempPathFactory) -> Run:
    return run_plant(hub, tmp_path_factory.mktemp("first"), lockstep_config(hub))


# --- lockstep ----------------------------------------------------------------------------------


def test_lockstep_runs_exactly_the_duration(lockstep_run: Run) -> None:
    run = lockstep_run
    assert run.returncode == 0, run.stderr
    assert run.ready["clock"] == "lockstep"
    assert run.ready["rate_hz"] == RATE_HZ
    assert run.times == [k * DT_US for k in range(100)]
    states = hil_states(run.truth)
    assert [m.time_usec for m in states] == run.times
    stamps = {round(r.timestamp_s * 1e6) for r in read_tlog(run.truth)}
    assert stamps == {START_US + t for t in run.times}  # the start plus simulation time


def test_lockstep_status_frames_follow_the_dbc_cycles(lockstep_run: Run) -> None:
    # Sim time 0 .. 1.98 s: one status per 20 ms (100), one trim status per 100 ms (20),
    # one heartbeat per 1 s (2), all from t = 0, and at the end the STOPPED heartbeat of the
    # planned stop.
    frames = lockstep_run.frames
    assert frames[can_db.frame_id(BOW_STATUS)] == 100
    assert frames[can_db.frame_id(STERN_STATUS)] == 100
    assert frames[can_db.frame_id(TRIM_STATUS)] == 20
    for node in ("BOW_SERVO", "STERN_SERVO", "TRIM_PUMP"):
        assert frames[can_db.frame_id(HEARTBEATS[node])] == 2 + 1


def test_commanded_planes_show_up_in_the_truth(lockstep_run: Run) -> None:
    rows = decode_truth(complete_messages(lockstep_run.truth))
    assert len(rows) == 100
    bow = [math.degrees(r.bow_rad) for r in rows]
    stern = [math.degrees(r.stern_rad) for r in rows]
    assert bow[0] == pytest.approx(0.0, abs=1e-6)  # failsafe until the first command
    assert all(b1 >= b0 - 1e-4 for b0, b1 in itertools.pairwise(bow))
    assert 7.0 < bow[-1] <= BOW_CMD_DEG + 1e-3
    assert STERN_CMD_DEG - 1e-3 <= stern[-1] < 0.7 * STERN_CMD_DEG
    assert rows[-1].time_s == pytest.approx(1.98)


def test_status_file_has_the_counters(lockstep_run: Run) -> None:
    s = lockstep_run.status
    assert s["outcome"] == "duration"
    assert s["ticks"] == 100
    assert s["lockstep_waits"] == 100
    assert s["plane_cmds"] == 100
    assert s["lockstep_timeouts"] == 0
    assert s["sim_time_s"] == pytest.approx(2.0)
    assert s["lockstep_wait_max_s"] <= s["lockstep_wait_total_s"]
    # The waits are part of the loop (and the loop's time is wall time, not simulated).
    assert s["lockstep_wait_total_s"] <= s["loop_wall_s"]
    assert s["nodes"]["BOW_SERVO"]["accepted"] == 100
    assert s["nodes"]["STERN_SERVO"]["accepted"] == 100
    assert s["nodes"]["BOW_SERVO"]["rejected_total"] == 0
    # The fake never sends TRIM_CMD: the pump awaits its first command, not in failsafe.
    assert s["nodes"]["TRIM_PUMP"]["in_failsafe"] is False
    assert s["nodes"]["TRIM_PUMP"]["awaiting_command"] is True
    assert s["nodes"]["BOW_SERVO"]["awaiting_command"] is False
    # Ideal sensors: ATTITUDE, ODOMETRY and HIL_SENSOR per tick.
    assert s["sensor_link"]["sent"] == 300
    assert s["can_sent"] == sum(lockstep_run.frames.values())


def test_two_runs_give_byte_identical_logs(
    lockstep_run: Run, hub: CanHub, tmp_path_factory: pytest.TempPathFactory
) -> None:
    again = run_plant(hub, tmp_path_factory.mktemp("again"), lockstep_config(hub))
    assert again.returncode == 0, again.stderr
    assert again.truth.read_bytes() == lockstep_run.truth.read_bytes()
    assert again.sensors.read_bytes() == lockstep_run.sensors.read_bytes()


def test_garbage_frames_do_not_disturb_the_run(
    lockstep_run: Run, hub: CanHub, tmp_path_factory: pytest.TempPathFactory
) -> None:
    run = run_plant(hub, tmp_path_factory.mktemp("garbage"), lockstep_config(hub), garbage_at=30)
    assert run.returncode == 0, run.stderr
    s = run.status
    assert s["ticks"] == 100
    assert s["damaged_plane_cmds"] == 2  # bad CRC, bad length: neither answered a tick
    assert s["plane_cmds"] == 100
    assert s["nodes"]["BOW_SERVO"]["rejected"] == {
        "length": 1,
        "crc": 1,
        "counter_repeat": 0,
        "counter_skip": 0,
        "range": 0,
        "mac": 0,
        "replay": 0,
    }
    assert s["nodes"]["TRIM_PUMP"]["rejected"]["crc"] == 1
    assert s["frames_ignored"] == 2  # the unknown standard ID and the extended one
    # Rejected frames change no command: the truth is the clean run's, byte for byte.
    assert run.truth.read_bytes() == lockstep_run.truth.read_bytes()


def test_no_answer_fails_after_the_lockstep_timeout(
    hub: CanHub, tmp_path_factory: pytest.TempPathFactory
) -> None:
    body = lockstep_config(hub, timeout_s=0.5)
    run = run_plant(hub, tmp_path_factory.mktemp("silent"), body, answer=False)
    assert run.returncode != 0
    assert "autopilot not answering" in run.stderr
    assert run.times == [0]  # tick 0 went out, and the plant waited for its answer
    assert len(hil_states(run.truth)) == 1
    assert run.status["outcome"] == "autopilot not answering"
    assert run.status["lockstep_timeouts"] == 1
    assert run.status["lockstep_wait_total_s"] >= 0.5


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM])
def test_signal_mid_run_exits_cleanly_with_complete_logs(
    stop_signal: signal.Signals, hub: CanHub, tmp_path_factory: pytest.TempPathFactory
) -> None:
    out = tmp_path_factory.mktemp(stop_signal.name)
    # No duration: runs until stopped.
    run = run_plant(hub, out, lockstep_config(hub, None), stop_signal=stop_signal, stop_after=40)
    assert run.returncode == 0, run.stderr
    ticks = run.status["ticks"]
    assert run.status["outcome"] == "stopped"
    assert ticks >= 40
    assert len(hil_states(run.truth)) == ticks
    assert run.times == [k * DT_US for k in range(ticks)]
    sent = [m for m in complete_messages(run.sensors) if m.get_type() == "HIL_SENSOR"]
    assert len(sent) == ticks


# --- real time, command line ---------------------------------------------------------------------


def test_realtime_smoke(hub: CanHub, tmp_path_factory: pytest.TempPathFactory) -> None:
    body = lockstep_config(hub, 1.0)
    run = run_plant(hub, tmp_path_factory.mktemp("realtime"), body, "--realtime")
    assert run.returncode == 0, run.stderr
    assert run.ready["clock"] == "realtime"
    ticks = run.status["ticks"]
    assert 40 <= ticks <= 50
    timing = run.status["realtime"]
    assert timing["late_max_ms"] >= timing["late_p50_ms"] >= 0.0
    # Sim time is k * dt of the wall clock's tick k: skipped periods are integrated too.
    assert ticks + run.status["skipped_periods"] == 50
    assert run.status["sim_time_s"] == pytest.approx(1.0)
    assert all(t % DT_US == 0 for t in run.times)
    assert run.times == sorted(set(run.times))
    assert run.times[-1] <= 49 * DT_US
    assert run.status["nodes"]["BOW_SERVO"]["accepted"] > 0


def test_realtime_survives_the_hub_dying(tmp_path: Path) -> None:
    # python-can-remote's hub relays every frame: its death fails the plant's sends.
    # (The UDP bus's hub is not on the frames' path: its death fails nothing.)
    remote = CanHub(interface="remote")
    with remote as own_hub, MavEndpoint("udpin", "127.0.0.1", 0, 1, 1) as listener:
        config = _write_config(tmp_path / "plant.toml", lockstep_config(own_hub, 1.5))
        command = [sys.executable, "-m", "plant_sim", "--config", str(config), "--realtime"]
        command += ["--sensor-port", str(listener.port), "--status", str(tmp_path / "s.json")]
        proc = subprocess.Popen(
            command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        try:
            _read_ready(proc)
            decoder, samples = SensorDecoder(), 0
            while samples < 10:
                msg = listener.recv(WAIT_S)
                assert msg is not None, "the plant sent no sensor data"
                samples += decoder.feed(msg) is not None
            own_hub.close()
            _, stderr = proc.communicate(timeout=WAIT_S)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == 0, stderr
    status = json.loads((tmp_path / "s.json").read_text())
    assert status["outcome"] == "duration"
    assert status["ticks"] + status["skipped_periods"] == 75
    assert status["can_send_errors"] > 0
    assert status["last_bus_error"] is not None


class ListeningPlant(PlantProcess):
    """The pattern of tools.bench.realtime's harness: watch what ``serve_bus`` reads and
    note which tick each answering PLANE_CMD is handled at."""

    def __init__(self, config: PlantProcessConfig) -> None:
        super().__init__(config)
        self.served: list[float] = []
        self.answered: list[float] = []
        self.stamps: list[float] = []

    def serve_bus(self, t: float) -> None:
        self.served.append(t)
        self.stamps.append(self.sensors_sent_s)
        while (frame := self.receive(0.0)) is not None:
            if self.handle_frame(frame, t):
                self.answered.append(t)


def test_realtime_hook_serves_the_bus_between_ticks(tmp_path: Path) -> None:
    can_config = CanConfig(interface="virtual", channel=f"plant-{uuid.uuid4()}")
    fake = FakeAutopilot(can_config)
    try:
        config = load_plant_process_config(
            {
                "rate_hz": RATE_HZ,
                "duration_s": 0.3,
                "clock": "realtime",
                "can": dataclasses.asdict(can_config),
                "sensor_link": {"port": fake.port},
            }
        )
        with ListeningPlant(config) as plant:
            plant.run()
    finally:
        fake.close()
    ticks = plant.counters.ticks
    assert ticks + plant.counters.skipped_periods == 15
    # Once per emitted tick, at its simulation time, after its HIL_SENSOR went out.
    assert len(plant.served) == ticks
    assert all(round(t * 1e6) % DT_US == 0 for t in plant.served)
    assert plant.served == sorted(set(plant.served))
    assert all(math.isfinite(s) for s in plant.stamps) and plant.stamps == sorted(plant.stamps)
    assert [round(t * 1e6) for t in plant.served] == fake.times[: len(plant.served)]
    # The fake autopilot answers each sample at once: the answers are heard in the ticks
    # that follow (on a loaded host two may fall in one).
    assert plant.answered == sorted(plant.answered)
    assert len(plant.answered) >= ticks - 2
    assert plant.counters.plane_cmds == len(plant.answered)


def test_handle_frame_tells_an_answer_from_a_damaged_or_other_frame() -> None:
    config = PlantProcessConfig(
        can=CanConfig(interface="virtual", channel=f"plant-{uuid.uuid4()}"),
        sensor_link=UdpLinkConfig(role="udpout", port=9),
    )
    encoder = FrameEncoder()
    with PlantProcess(config) as plant:
        assert plant.receive(0.0) is None
        assert plant.handle_frame(encoder.encode(PLANE_CMD, _plane_values()), 0.0)
        assert not any(plant.handle_frame(frame, 0.0) for frame in _garbage(FrameEncoder()))
        assert plant.counters.plane_cmds == 1
        assert plant.counters.damaged_plane_cmds == 2  # bad CRC and bad length on its ID
        assert plant.counters.can_received == 6


def test_help() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "plant_sim", "--help"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=WAIT_S,
        check=False,
    )
    assert done.returncode == 0
    for option in ("--config", "--duration", "--realtime", "--can-interface", "--sensor-port"):
        assert option in done.stdout


def test_bad_config_fails_with_a_one_line_reason(tmp_path: Path) -> None:
    config = _write_config(tmp_path / "bad.toml", "rate_hz = 50.0\nrate_hzz = 10.0\n")
    done = subprocess.run(
        [sys.executable, "-m", "plant_sim", "--config", str(config)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=WAIT_S,
        check=False,
    )
    assert done.returncode == 1
    assert done.stdout == ""  # no READY
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "rate_hzz" in lines[0]


# --- configuration (in process) ------------------------------------------------------------------


def test_sensor_preset_by_name_or_table() -> None:
    by_name = load_plant_process_config({"plant": {"sensors": "realistic"}})
    assert by_name.plant.sensors == sensor_preset("realistic")
    table = load_plant_process_config({"plant": {"sensors": {"seed": 7}}})
    assert table.plant.sensors.seed == 7
    assert table.plant.sensors.heave_velocity_available
    with pytest.raises(ConfigError, match="choppy"):
        load_plant_process_config({"plant": {"sensors": "choppy"}})
    with pytest.raises(ConfigError, match=r"plant\.sensors"):
        load_plant_process_config({"plant": {"sensors": 3}})


def test_faults_are_read_in_file_units() -> None:
    cfg = load_plant_process_config(
        {
            "plant": {
                "faults": [
                    {"start_s": 1.0, "target": "bow", "kind": "bias", "value": 2.0},
                    {"start_s": 2.0, "end_s": 3.0, "target": "depth_sensor", "kind": "dropout"},
                ]
            }
        }
    )
    bias, dropout = cfg.plant.faults
    assert bias.value == pytest.approx(deg_to_rad(2.0))
    assert (dropout.start_s, dropout.end_s, dropout.value) == (2.0, 3.0, None)
    with pytest.raises(ConfigError, match=r"plant\.faults\[0\]"):
        load_plant_process_config({"plant": {"faults": [{"start_s": 1.0, "target": "bow"}]}})


def test_sea_as_one_state_or_a_schedule() -> None:
    one = load_plant_process_config({"plant": {"sea": {"sea_state": 6, "seed": 3}}})
    (event,) = one.plant.sea.events
    assert (event.start_s, event.sea.sea_state, event.sea.seed) == (0.0, 6, 3)
    schedule = load_plant_process_config(
        {
            "plant": {
                "sea": {
                    "crossfade_s": 5.0,
                    "events": [
                        {"start_s": 0.0, "sea": {"sea_state": 1}},
                        {"start_s": 30.0, "sea": {"sea_state": 6}},
                    ],
                }
            }
        }
    )
    assert [e.sea.sea_state for e in schedule.plant.sea.events] == [1, 6]
    assert schedule.plant.sea.crossfade_s == 5.0
    with pytest.raises(ConfigError, match="sea_stat"):
        load_plant_process_config({"plant": {"sea": {"sea_stat": 6}}})


def test_process_config_fields_and_validation() -> None:
    cfg = load_plant_process_config(
        {
            "rate_hz": 25.0,
            "duration_s": 0.05,
            "clock": "realtime",
            "sensor_link": {"port": 15000},  # role: the plant's default, udpout
            "nodes": {"plane_timeout_s": 0.3},
            "plant": {"initial_depth_ft": 12.0},
        }
    )
    assert (cfg.rate_hz, cfg.clock) == (25.0, "realtime")
    assert (cfg.sensor_link.role, cfg.sensor_link.port) == ("udpout", 15000)
    assert cfg.nodes.plane_timeout_s == 0.3
    assert cfg.plant.initial_depth_ft == 12.0
    assert cfg.tick_limit == 2  # t = 0 and 0.04 s are before 0.05 s
    assert PlantProcessConfig(duration_s=2.0).tick_limit == 100
    assert PlantProcessConfig().sensor_link.port == 14560
    assert (
        load_plant_process_config({"sensor_link": {"host": "localhost"}}).sensor_link.port == 14560
    )
    for table, match in (
        ({"rate_hzz": 1.0}, "rate_hzz"),
        ({"rate_hz": 3.0}, "microseconds"),
        ({"duration_s": -1.0}, "duration_s"),
        ({"clock": "wall"}, "clock"),
        ({"sensor_link": {"role": "udpin"}}, "udpout"),
        ({"lockstep_timeout_s": 0.0}, "lockstep_timeout_s"),
    ):
        with pytest.raises(ConfigError, match=match):
            load_plant_process_config(table)


def test_control_period_must_be_whole_plant_steps() -> None:
    assert substeps(0.04, 0.02) == 2
    assert substeps(0.02, 0.005) == 4
    with pytest.raises(PlantProcessError, match="whole number"):
        substeps(0.01, 0.02)
    with pytest.raises(PlantProcessError, match="whole number"):
        substeps(0.02, 0.003)
