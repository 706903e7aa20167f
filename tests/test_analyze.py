"""tools.analyze on synthetic run directories the tests write themselves, with known answers."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hil.can_db import BOW_STATUS, PLANE_CMD, FrameEncoder
from hil.mavlink import mavlink
from hil.sensor_link import encode_truth
from hil.tlog import TlogWriter
from plant_sim.plant import TruthSample
from tools import analyze
from tools import telemetry as tm

RATE_HZ = 50.0
TICKS = 1000  # 20 s
WALL0 = 1_700_000_000.0
#: Wall time per plant tick in the synthetic candump log (lockstep runs faster than real time).
WALL_PER_TICK = 0.013


def truth_depth(t: np.ndarray) -> np.ndarray:
    """30 ft, with 31 ft for 5 s <= t < 6 s (50 of the 1000 ticks)."""
    return np.where((t >= 5.0) & (t < 6.0), 31.0, 30.0)


def bow_deg(t: np.ndarray) -> np.ndarray:
    """The bow plane at its +30 deg limit for the first 2 s (10 % of the run), then 5 deg."""
    return np.where(t < 2.0, 30.0, 5.0)


def write_truth(path: Path, ticks: int = TICKS, start_s: float = 0.0) -> None:
    """``ticks`` plant ticks, stamped ``start_s`` + simulation time."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    t = np.arange(ticks) / RATE_HZ
    depth, bow = truth_depth(t), np.radians(bow_deg(t))
    with TlogWriter(path) as log:
        for k in range(ticks):
            sample = TruthSample(
                time_s=float(t[k]),
                state=np.array([0.0, 0.0, 0.01, depth[k]]),
                elevation_ft=0.5 * math.sin(t[k]),
                wave_load=np.array([1000.0, -2000.0]),
                actuators=np.array([bow[k], 0.0, 10.0]),
                effective_input=np.zeros(3),
                at_surface=False,
            )
            usec = round(t[k] * 1e6)
            stamp = round(start_s * 1e6) + usec
            log.write_messages(mav, encode_truth(mav, sample, usec), stamp)


def write_gcs(
    path: Path, wall_offset_s: float = 0.0, seq_skip_at: int | None = None
) -> list[tuple[float, str]]:
    """A vehicle log: ATTITUDE at 10 Hz, depth_ref = 30 ft at 1 Hz, a second component's
    heartbeats, and STATUSTEXTs; stamps = sim time + ``wall_offset_s``. Returns the texts."""
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    other = mavlink.MAVLink(None, srcSystem=1, srcComponent=2)
    texts = [
        (3.0, "Fault detected, isolated: stern plane jammed"),  # a false alarm
        (3.5, "Stern plane fault cleared"),
        (12.3, "Fault detected, isolated: bow plane jammed"),
        (15.0, "Bow plane fault cleared"),
    ]
    pending = list(texts)
    with TlogWriter(path) as log:
        for k in range(200):
            t = k / 10.0
            stamp = round((t + wall_offset_s) * 1e6)
            if seq_skip_at is not None and k == seq_skip_at:
                vehicle.seq = (vehicle.seq + 3) % 256  # three packets lost on the way
            msgs = [vehicle.attitude_encode(round(t * 1000), 0.0, 0.01, 0.0, 0.0, 0.0, 0.0)]
            if k % 10 == 0:
                msgs.append(vehicle.named_value_float_encode(round(t * 1000), b"depth_ref", 30.0))
            while pending and pending[0][0] <= t + 1e-9:
                msgs.append(vehicle.statustext_encode(2, pending.pop(0)[1].encode(), 0, 0))
            log.write_messages(vehicle, msgs, stamp)
            if k % 10 == 5:
                log.write_messages(other, [other.heartbeat_encode(18, 8, 0, 0, 0)], stamp)
    return texts


def candump_line(stamp: float, frame) -> str:
    return f"({stamp:.6f}) vcan0 {frame.arbitration_id:03X}#{bytes(frame.data).hex().upper()} R\n"


def write_can(
    path: Path, ticks: int = 100, skip_cmd_at: int | None = None, bad_crc_status_at: int = -1
) -> None:
    """Per tick a BOW_STATUS then a PLANE_CMD (bow = tick/10 deg), wall stamps WALL_PER_TICK
    apart, the PLANE_CMD halfway to the next tick. ``skip_cmd_at``: that tick's command
    is encoded but not logged (a counter gap); ``bad_crc_status_at``: that status frame's
    CRC byte is flipped."""
    enc = FrameEncoder()
    lines = []
    for k in range(ticks):
        wall = WALL0 + k * WALL_PER_TICK
        status = enc.encode(
            BOW_STATUS,
            {"MeasuredAngle": k / 10.0, "Ok": 1, "Jammed": 0, "OverLimit": 0,
             "CmdTimeoutFailsafe": 0, "AwaitingCmd": 0, "BusIntrusion": 0, "RejectedFrames": 0},
        )  # fmt: skip
        if k == bad_crc_status_at:
            status.data[-1] ^= 0xFF
        lines.append(candump_line(wall, status))
        cmd = enc.encode(PLANE_CMD, {"BowAngleCmd": k / 10.0, "SternAngleCmd": 0.0, "Mode": 1})
        if k != skip_cmd_at:
            lines.append(candump_line(wall + WALL_PER_TICK / 2, cmd))
    path.write_text("".join(lines))


def write_run(directory: Path, **gcs_kwargs) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    write_truth(directory / "truth.tlog")
    write_gcs(directory / "gcs.tlog", **gcs_kwargs)
    write_can(directory / "can.log", skip_cmd_at=20, bad_crc_status_at=99)
    (directory / "plant.toml").write_text(f"rate_hz = {RATE_HZ}\nduration_s = 20.0\n")
    faults = [
        {"action": "start", "kind": "jam", "target": "bow", "time_s": 12.0},
        {"action": "end", "kind": "jam", "target": "bow", "time_s": 14.0},
    ]
    (directory / "plant_status.json").write_text(json.dumps({"faults": faults}))
    return directory


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_run(tmp_path_factory.mktemp("run") / "synthetic", seq_skip_at=50)


@pytest.fixture(scope="module")
def metrics(run_dir: Path) -> dict:
    return analyze.analyze_run(tm.load_run(run_dir))


def test_tracking_metrics_against_the_gcs_depth_reference(metrics: dict) -> None:
    assert metrics["depth_reference_source"] == "gcs_depth_ref"
    assert metrics["max_depth_error_ft"] == pytest.approx(1.0, abs=1e-4)
    assert metrics["rms_depth_error_ft"] == pytest.approx(math.sqrt(50 / 1000), abs=1e-4)
    assert metrics["mean_depth_offset_ft"] == pytest.approx(50 / 1000, abs=1e-4)
    assert metrics["max_pitch_error_deg"] == pytest.approx(math.degrees(0.01), rel=1e-3)
    assert metrics["ticks"] == TICKS
    assert metrics["submerged_after_settle"] is True


def test_plane_saturation_and_activity(metrics: dict) -> None:
    assert metrics["bow_saturation_pct"] == pytest.approx(10.0)
    assert metrics["stern_saturation_pct"] == 0.0
    assert metrics["plane_saturation_pct"] == pytest.approx(10.0)
    # One 25 deg step in 19.98 s of signal.
    assert metrics["bow_tv_deg_per_min"] == pytest.approx(25.0 / 19.98 * 60.0, rel=1e-3)
    # Commands on CAN: bow 0..9.9 deg, never at 30.
    assert metrics["bow_cmd_saturation_pct"] == 0.0


def test_loop_rate_from_the_truth_ticks(metrics: dict) -> None:
    assert metrics["loop_rate_hz"] == pytest.approx(RATE_HZ)
    assert metrics["loop_jitter_ms"] == pytest.approx(0.0, abs=1e-6)
    assert metrics["gcs_attitude_rate_hz"] == pytest.approx(10.0)


def test_packet_loss_per_system_and_component(metrics: dict) -> None:
    links = metrics["mavlink_links"]
    assert set(links) == {"1/1", "1/2"}
    assert links["1/1"]["lost"] == 3
    assert links["1/2"]["lost"] == 0
    assert links["1/2"]["received"] == 20
    assert metrics["mavlink_packets_lost"] == 3


def test_fault_detection_delay_and_false_alarms(metrics: dict) -> None:
    assert metrics["faults_injected"] == 1
    assert metrics["fault_detection_delay_s"] == pytest.approx(0.3, abs=1e-6)
    assert metrics["fault_false_alarms"] == 1
    assert metrics["faults"][0]["end_s"] == 14.0


def test_fault_times_follow_the_vehicle_clock_with_wall_stamps(tmp_path: Path) -> None:
    """A MAVProxy-style log (wall-clock stamps): STATUSTEXT time from the last time_boot_ms."""
    run = write_run(tmp_path / "wall", wall_offset_s=1.7e9)
    m = analyze.analyze_run(tm.load_run(run))
    assert m["fault_detection_delay_s"] == pytest.approx(0.3, abs=1e-3)
    assert m["mavlink_packets_lost"] == 0


def test_can_counter_gap_and_bad_crc(metrics: dict) -> None:
    assert metrics["can_frames"] == 199
    assert metrics["can_rejected_counter_skip"] == 1
    assert metrics["can_rejected_crc"] == 1
    assert metrics["can_rejected_counter_repeat"] == 0
    assert metrics["can_rejected_total"] == 2


def test_can_stamps_map_onto_plant_ticks(run_dir: Path) -> None:
    run = tm.load_run(run_dir)
    assert run.can_clock == "status_ticks"
    # Frame 1 is tick 0's command, stamped halfway to tick 1.
    assert run.can_t[0] == pytest.approx(0.0)
    assert run.can_t[1] == pytest.approx(0.5 / RATE_HZ)
    assert run.can_t[-1] == pytest.approx(99.5 / RATE_HZ)


def test_can_stamps_on_the_truths_time_base_map_through_its_stamps(tmp_path: Path) -> None:
    """A lockstep run's logs: truth records and CAN frames stamped at the run's start plus
    simulation time (docs/metrics.md, "Time base"): each frame at its own stamp's time."""
    start = 1_766_000_000.0
    write_truth(tmp_path / "truth.tlog", ticks=100, start_s=start)
    enc = FrameEncoder()
    cmd = {"BowAngleCmd": 1.0, "SternAngleCmd": 0.0, "Mode": 1}
    sim = np.array([0.0, 0.02, 0.5, 1.98, 2.5])  # the last after the truth's end
    (tmp_path / "can.log").write_text(
        "".join(candump_line(start + t, enc.encode(PLANE_CMD, cmd)) for t in sim)
    )
    run = tm.load_run(tmp_path)
    assert run.can_clock == "truth_stamps"
    np.testing.assert_array_equal(run.can_t, sim)


def test_a_kernel_bus_in_lockstep_is_timed_by_its_status_frames(tmp_path: Path) -> None:
    """socketcan stamps frames on arrival (wall clock) while lockstep tlogs carry the run's
    start plus simulated time: the stamps overlap but do not share a clock."""
    run_dir = write_run(tmp_path / "vcan")
    write_truth(run_dir / "truth.tlog", start_s=WALL0)  # on the CAN log's stamps' span
    assert tm.load_run(run_dir).can_clock == "truth_stamps"
    (run_dir / "plant.toml").write_text(
        f'rate_hz = {RATE_HZ}\nclock = "lockstep"\n[can]\ninterface = "socketcan"\n'
    )
    assert tm.load_run(run_dir).can_clock == "status_ticks"
    assert tm.can_shares_the_tlogs_clock({"clock": "lockstep", "can": {"interface": "udp"}})
    assert tm.can_shares_the_tlogs_clock({"clock": "realtime", "can": {"interface": "socketcan"}})


def test_can_command_timing_on_the_wall_clock(tmp_path: Path) -> None:
    write_can(tmp_path / "can.log", ticks=50)
    m = analyze.analyze_run(tm.load_run(tmp_path))
    assert m["can_cmd_rate_hz"] == pytest.approx(1.0 / WALL_PER_TICK, rel=1e-3)
    assert m["can_cmd_jitter_ms"] == pytest.approx(0.0, abs=1e-3)
    assert m["can_rejected_total"] == 0


def test_truncated_logs_are_read_up_to_the_damage(tmp_path: Path) -> None:
    run = write_run(tmp_path / "cut")
    gcs, can = run / "gcs.tlog", run / "can.log"
    good_gcs, good_can = gcs.stat().st_size, can.stat().st_size
    with gcs.open("ab") as f:
        f.write(b"\x00\x05\xfd\x3b\x2a\x10\xfd\x09\x00")  # a stamp and half a packet
    with can.open("a") as f:
        f.write("(1700000009.000000) vcan0 18")  # cut mid-line
    m = analyze.analyze_run(tm.load_run(run))
    assert m["logs"]["gcs"]["truncated"] is True
    assert m["logs"]["gcs"]["stopped_at_byte"] == good_gcs
    assert m["logs"]["can"]["stopped_at_byte"] == good_can
    assert m["fault_detection_delay_s"] == pytest.approx(0.3, abs=1e-6)
    notes = analyze.damage_notes(m)
    assert any(f"byte {good_gcs}" in n for n in notes) and len(notes) == 2


def test_a_garbled_candump_line_stops_the_read(tmp_path: Path) -> None:
    write_can(tmp_path / "can.log", ticks=10)
    good = (tmp_path / "can.log").stat().st_size
    with (tmp_path / "can.log").open("a") as f:
        f.write("(1700000009.0) vcan0 zz#nothex R\n")
        f.write(candump_line(WALL0 + 1.0, FrameEncoder().encode(PLANE_CMD, {
            "BowAngleCmd": 0.0, "SternAngleCmd": 0.0, "Mode": 1})))  # fmt: skip
    log = tm.read_candump(tmp_path / "can.log")
    assert len(list(log)) == 20
    assert log.truncated and log.stopped_at_byte == good


def test_cli_json_report_and_compare(run_dir: Path, tmp_path: Path) -> None:
    other = write_run(tmp_path / "other")
    out_json, plots = tmp_path / "m.json", tmp_path / "plots"
    rc = analyze.main([str(run_dir), "--json", str(out_json), "--plots", str(plots)])
    assert rc == 0
    value = json.loads(out_json.read_text())
    assert value["mavlink_packets_lost"] == 3
    assert value["can_rejected_crc"] == 1
    report = (plots / "report.md").read_text()
    assert "| fault_detection_delay_s | 0.3 |" in report
    assert (plots / "depth.png").read_bytes()[:4] == b"\x89PNG"
    rc = analyze.main([str(run_dir), "--compare", str(other), "--plots", str(tmp_path / "cmp")])
    assert rc == 0
    table = (tmp_path / "cmp" / "report.md").read_text()
    assert "| metric | synthetic | other |" in table
    assert "| mavlink_packets_lost | 3 | 0 |" in table


def test_missing_directory_is_a_clear_error(tmp_path: Path, capsys) -> None:
    assert analyze.main([str(tmp_path / "nowhere")]) == 2
    assert "no such log directory" in capsys.readouterr().err
    with pytest.raises(tm.RunDirError, match=r"no truth\.tlog"):
        tm.load_run(tmp_path)


def test_reference_replayed_through_the_guidance_when_the_config_is_there(tmp_path: Path) -> None:
    run = write_run(tmp_path / "replay")
    (run / "autopilot.toml").write_text("[core]\nrate_hz = 50.0\n")  # no depth targets: a hold
    m = analyze.analyze_run(tm.load_run(run))
    assert m["depth_reference_source"] == "guidance_replay"
    assert m["max_depth_error_ft"] == pytest.approx(1.0, abs=1e-4)


def test_a_ground_station_log_alone(tmp_path: Path) -> None:
    """A MAVProxy recording of the vehicle: no truth, no CAN; link and event metrics only."""
    write_gcs(tmp_path / "flight.tlog", wall_offset_s=1.7e9, seq_skip_at=10)
    m = analyze.analyze_run(tm.load_run(tmp_path / "flight.tlog"))
    assert "max_depth_error_ft" not in m
    assert m["mavlink_packets_lost"] == 3
    assert m["faults_injected"] == 0
    assert m["fault_false_alarms"] == 2  # with no injected fault, every raise is false


def test_events_from_statustexts_and_heartbeats() -> None:
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    sub, armed = mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

    def beat(mode: int, arm: bool):
        return vehicle.heartbeat_encode(sub, 12, custom | (armed if arm else 0), mode, 4)

    def text(severity: int, words: str):
        return vehicle.statustext_encode(severity, words.encode(), 0, 0)

    log = [
        (0.0, beat(3, False)), (1.0, beat(3, True)), (2.0, text(4, "Disturbance detected: x")),
        (3.0, text(2, "Fault detected, isolated: bow plane jammed")), (4.0, beat(2, True)),
        (5.0, text(2, "GCS failsafe: heartbeat lost")), (6.0, beat(2, False)),
        (7.0, text(6, "Bow plane fault cleared")), (8.0, text(6, "hello")),
    ]  # fmt: skip
    events = tm.run_events([(t, t, m) for t, m in log])
    assert [(e.time_s, e.kind) for e in events] == [
        (0.0, "mode"), (1.0, "arm"), (2.0, "detected"), (3.0, "fault"), (4.0, "mode"),
        (5.0, "failsafe"), (6.0, "disarm"), (7.0, "cleared"), (8.0, "text"),
    ]  # fmt: skip
    assert events[0].text == "mode AUTO" and events[4].text == "mode ALT_HOLD"
    assert events[3].level == "CRITICAL"


def test_plots_shade_the_window_and_mark_the_events(run_dir: Path, tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = tm.load_run(run_dir)
    m = analyze.analyze_run(run, settle_s=4.0)
    fig, ax = plt.subplots()
    analyze.mark_run(ax, (m["window_start_s"], m["window_end_s"]), tm.run_events(run.gcs))
    (window,) = ax.patches
    assert window.get_x() == pytest.approx(4.0) and window.get_width() == pytest.approx(15.98)
    # The synthetic log's two faults and two clears, each a line at its time with its text.
    lines = sorted(line.get_xdata()[0] for line in ax.get_lines())
    assert lines == pytest.approx([3.0, 3.5, 12.3, 15.0])
    assert any("bow plane jammed" in t.get_text() for t in ax.texts)
    plt.close(fig)
    assert analyze.write_plots([run], tmp_path, [m]) == ["depth.png", "planes.png", "pitch.png"]
