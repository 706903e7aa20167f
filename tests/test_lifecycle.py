"""The runner as a service: stop signals, parent death, output-directory locks, one-line
errors for a bad --out and for settings the runner owns; ``hil list``; the progress lines."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from hil import lifecycle, progress
from hil.__main__ import main
from hil.config import load_toml
from hil.lifecycle import DirLock, Interrupted, LockError, PortLock, StopSignals
from hil.mavlink import MavEndpoint, mavlink
from hil.net import free_port
from hil.progress import Progress
from plant_sim.runtime import load_plant_process_config
from tests.processes import REPO, alive, kill_all, start_runner, wait_children, wait_for

#: hil.lifecycle's bound: a runner killed with SIGKILL leaves nothing after 2 s.
ORPHAN_BOUND_S = 2.0
SLEEPER = (
    "from hil.lifecycle import die_with_parent; die_with_parent(); import time; time.sleep(60)"
)


# -- parent death -------------------------------------------------------------------------------
def _spawn_with_middle(tmp_path: Path, env_for_child: bool) -> tuple[subprocess.Popen, int]:
    """A middle process that starts a sleeper (with the runner's environment or without)
    and prints its pid; returns the middle process and the sleeper's pid."""
    script = textwrap.dedent(
        f"""
        import subprocess, sys, time
        from hil.lifecycle import child_env
        env = child_env() if {env_for_child!r} else None
        child = subprocess.Popen([sys.executable, "-c", {SLEEPER!r}], env=env)
        print(child.pid, flush=True)
        time.sleep(60)
        """
    )
    middle = subprocess.Popen(
        [sys.executable, "-c", script], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    assert middle.stdout is not None
    return middle, int(middle.stdout.readline())


def test_a_child_of_a_killed_runner_ends_by_itself(tmp_path: Path) -> None:
    middle, child = _spawn_with_middle(tmp_path, env_for_child=True)
    try:
        time.sleep(1.0)  # the child has called die_with_parent by now (it imports little)
        middle.kill()
        middle.wait()
        wait_for(lambda: not alive(child), ORPHAN_BOUND_S, f"the orphan {child} to end")
    finally:
        kill_all([child])


def test_a_process_started_by_hand_is_left_alone(tmp_path: Path) -> None:
    middle, child = _spawn_with_middle(tmp_path, env_for_child=False)
    try:
        time.sleep(1.0)
        middle.kill()
        middle.wait()
        time.sleep(ORPHAN_BOUND_S)
        assert alive(child)
    finally:
        kill_all([child])


def test_a_child_whose_runner_died_before_it_looked_ends() -> None:
    # The parent the environment names is not this process's parent: it died before the
    # child checked (the watcher's case, which prctl cannot cover).
    env = {**os.environ, lifecycle.PARENT_ENV: str(os.getpid() + 1_000_000)}
    child = subprocess.Popen([sys.executable, "-c", SLEEPER], cwd=REPO, env=env)
    try:
        assert child.wait(timeout=30) != 0
    finally:
        kill_all([child.pid])


# -- stop signals ---------------------------------------------------------------------------------
def test_stop_signals_raise_outside_deferred_blocks_only() -> None:
    before = signal.getsignal(signal.SIGTERM)  # SIG_DFL, or coverage's own under `make test`
    with StopSignals() as signals:
        with signals.deferred():
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(0.05)
        assert signals.received == signal.SIGHUP
        with pytest.raises(Interrupted) as caught:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)
        assert caught.value.signum == signal.SIGTERM
        assert signals.received == signal.SIGHUP  # the first one stays
    assert signal.getsignal(signal.SIGTERM) == before


def _runner_into(out: Path, tmp_path: Path, *extra: str) -> subprocess.Popen[bytes]:
    return start_runner(["run", "scenarios/sitl.toml", "--out", str(out), *extra], tmp_path)


def _truth_growing(out: Path) -> bool:
    truth = out / "truth.tlog"
    return truth.exists() and truth.stat().st_size > 20_000


@pytest.mark.untraced
@pytest.mark.parametrize(
    ("signum", "realtime"),
    [
        (signal.SIGTERM, False),  # timeout, systemd, CI
        (signal.SIGINT, True),  # Ctrl-C of a real-time run
        (signal.SIGHUP, False),  # the terminal closed
    ],
    ids=["SIGTERM-lockstep", "SIGINT-realtime", "SIGHUP-lockstep"],
)
def test_a_stop_signal_stops_every_child_and_writes_an_interrupted_summary(
    tmp_path: Path, signum: signal.Signals, realtime: bool
) -> None:
    out = tmp_path / "run"
    runner = _runner_into(out, tmp_path, *(["--realtime"] if realtime else []))
    pids: dict[str, int] = {}
    try:
        pids = wait_children(runner)
        wait_for(lambda: _truth_growing(out), 120.0, "the run to be under way")
        runner.send_signal(signum)
        assert runner.wait(60) == 128 + signum
        for name, pid in pids.items():
            assert not alive(pid), f"{name} (pid {pid}) outlived the runner"
        summary = json.loads((out / "summary.json").read_text())
        assert summary["interrupted"]["signal"] == signum.name
        assert summary["ok"] is False
        assert summary["exit_codes"] == {"plant_sim": 0, "autopilot": 0}
        assert list(summary["exit_codes"]) == ["plant_sim", "autopilot"]  # in stop order
        # The metrics so far, from a complete (closed) truth log.
        assert 0 < summary["simulated_s"] < 600.0
        assert summary["truth_log_truncated"] is False
        assert "rms_depth_error_ft" in summary
        assert f"stopped by {signum.name}" in (tmp_path / "runner.stderr").read_text()
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait()
        kill_all(list(pids.values()))


@pytest.mark.untraced
def test_a_realtime_run_serves_a_gcs_endpoint_and_ends_at_its_duration(tmp_path: Path) -> None:
    duration_s = 4.0
    scenario = tmp_path / "short.toml"
    scenario.write_text(
        (REPO / "scenarios/sitl.toml")
        .read_text()
        .replace("duration_s = 600.0", f"duration_s = {duration_s}")
    )
    port = free_port()
    station = MavEndpoint("udpin", "127.0.0.1", port, 255, 190)  # listens before the vehicle
    out = tmp_path / "run"
    runner = start_runner(
        [
            "run",
            str(scenario),
            "--realtime",
            "--gcs",
            f"udpout:127.0.0.1:{port}",
            "--out",
            str(out),
        ],
        tmp_path,
    )
    try:
        beats = []
        deadline = time.monotonic() + 60.0
        while runner.poll() is None and time.monotonic() < deadline:
            beats += [m for m in station.recv_all(0.1) if m.get_type() == "HEARTBEAT"]
        assert runner.wait(60) == 0, (tmp_path / "runner.stderr").read_text()
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait()
        station.close()
    assert beats and all(m.type == mavlink.MAV_TYPE_SUBMARINE for m in beats)
    summary = json.loads((out / "summary.json").read_text())
    assert "interrupted" not in summary
    assert summary["simulated_s"] == pytest.approx(duration_s, abs=0.1)


@pytest.mark.untraced
def test_sigkill_of_the_runner_leaves_no_process_behind(tmp_path: Path) -> None:
    out = tmp_path / "run"
    runner = _runner_into(out, tmp_path)
    pids: dict[str, int] = {}
    try:
        pids = wait_children(runner)
        wait_for(lambda: _truth_growing(out), 120.0, "the run to be under way")
        runner.kill()
        runner.wait()
        wait_for(
            lambda: not any(alive(p) for p in pids.values()),
            ORPHAN_BOUND_S,
            f"the hub, the autopilot and the plant ({pids}) to end",
        )
    finally:
        kill_all(list(pids.values()))


# -- output directory, settings -----------------------------------------------------------------
def test_a_locked_directory_is_refused_and_freed_with_its_holder(tmp_path: Path) -> None:
    refused = pytest.raises(LockError, match=rf"in use by a live run \(pid {os.getpid()}\)")
    with DirLock(tmp_path), refused:
        DirLock(tmp_path).acquire()
    with DirLock(tmp_path):
        pass


def test_a_ground_station_port_is_held_host_wide() -> None:
    name = f"udpout:127.0.0.1:{os.getpid() % 50000 + 10000}"
    with PortLock(name), pytest.raises(LockError, match=name):
        PortLock(name).acquire()


@pytest.mark.parametrize("kind", ["file", "under_file", "unwritable"])
def test_a_bad_out_is_a_one_line_error(
    tmp_path: Path, kind: str, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "blocker"
    blocker.write_text("not a directory")
    # /proc takes no new directory, even from root (whom a chmod would not stop).
    out = {"file": blocker, "under_file": blocker / "run", "unwritable": Path("/proc/hil-out")}
    assert main(["run", str(REPO / "scenarios/calm_hold.toml"), "--out", str(out[kind])]) == 1
    err = capsys.readouterr().err
    assert err.startswith("hil: error: ") and err.count("\n") == 1
    assert str(blocker if kind != "unwritable" else out[kind]) in err


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ("[autopilot.gcs_link]\nport = 14550", "gcs_link"),
        ('[autopilot]\nclock = "realtime"', "clock"),
        ("[autopilot.sensor_link]\nport = 14560", "sensor_link"),
        ('[autopilot]\nstatus_path = "x.json"', "status_path"),
        ("[autopilot.core]\nrate_hz = 100.0", "rate_hz"),
        ("[plant.sea]\nseed = 7", "seed"),
        ("[autopilot]\nlog_start_usec = 5", "log_start_usec"),
        ('[autopilot]\ncan_key_file = "k.key"', "can_key_file"),
        ("[[plant.sea.events]]\nstart_s = 0.0\nsea = { sea_state = 1, seed = 7 }", "events[0]"),
        ("[plant]\ninitial_tank_slug = 1.0", "initial_tank_slug"),
        ("[plant_sim]\nrate_hz = 10.0", "[plant_sim] rate_hz"),
        ('[plant_sim]\ntruth_tlog = "t.tlog"', "[plant_sim] truth_tlog"),
        ("[plant_sim.sensor_link]\nport = 14560", "[plant_sim] sensor_link"),
        ("[plant_sim]\nrealtime_nice = 1.5", "realtime_nice"),
        ("[plant_sim]\nnice = -10", "['nice']"),
    ],
)
def test_a_setting_the_runner_owns_is_refused_by_name(
    tmp_path: Path, table: str, key: str, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario = tmp_path / "owned.toml"
    # pretrim: the runner then sets the plant's trim tank itself.
    scenario.write_text(f'name = "owned"\n[run]\nduration_s = 10.0\npretrim = true\n{table}\n')
    assert main(["run", str(scenario), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and key in err and "hil: error:" in err
    assert not (tmp_path / "out").exists()  # refused before anything started


@pytest.mark.untraced
def test_a_scenarios_plant_sim_table_reaches_the_plant_process(tmp_path: Path) -> None:
    """[plant_sim] holds the plant process's own settings: the runner writes them into
    plant.toml beside its own, and the plant runs on them."""
    scenario = tmp_path / "plant_sim.toml"
    scenario.write_text(
        'name = "plant_sim"\n[run]\nduration_s = 1.0\n'
        "[plant_sim]\nlockstep_timeout_s = 3.5\nrealtime_nice = 5\n"
    )
    out = tmp_path / "out"
    assert main(["run", str(scenario), "--out", str(out), "--quiet"]) == 0
    config = load_plant_process_config(load_toml(out / "plant.toml"))
    assert (config.lockstep_timeout_s, config.realtime_nice) == (3.5, 5)
    assert config.truth_tlog == str(out / "truth.tlog")  # the runner's own settings stay
    assert json.loads((out / "summary.json").read_text())["ok"]


def test_a_ground_station_endpoint_of_a_live_run_is_refused_by_name(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # As another hil sitl on this host holds the default endpoint: never two vehicles there.
    with PortLock("udpout:127.0.0.1:14550"):
        assert main(["sitl", "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "ground station udpout:127.0.0.1:14550 is in use by a live run" in err


def test_gcs_needs_the_realtime_clock(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["run", str(REPO / "scenarios/calm_hold.toml"), "--out", str(tmp_path / "o")]
    assert main([*argv, "--gcs", "udpout:127.0.0.1:14551"]) == 1
    assert "--gcs needs --realtime" in capsys.readouterr().err


def test_a_log_start_in_real_time_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["run", str(REPO / "scenarios/calm_hold.toml"), "--out", str(tmp_path / "o")]
    assert main([*argv, "--realtime", "--log-start-usec", "1000000"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--log-start-usec is for lockstep runs" in err
    assert not (tmp_path / "o").exists()  # refused before anything started


def test_a_remote_gcs_is_refused_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sitl", "--gcs", "udpout:10.0.0.1:14550"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "udpout:10.0.0.1:14550" in err and "loopback" in err


# -- list, progress -------------------------------------------------------------------------------
def test_list_prints_every_scenario_with_its_description(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    files = sorted((REPO / "scenarios").glob("*.toml"))
    assert len(lines) == len(files)
    for line, path in zip(lines, files, strict=True):
        assert path.name in line
        assert line.split(None, 1)[1].strip()  # a description
    assert any("disarmed in MANUAL" in line for line in lines)


def _telemetry() -> list[object]:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    armed = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return [
        mav.heartbeat_encode(
            mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, armed, 2, 4
        ),
        mav.global_position_int_encode(12_000, 0, 0, -6096, -6096, 0, 0, 0, 0),  # 20 ft down
        mav.nav_controller_output_encode(0, 0, 0, 0, 0, 0.3048, 0, 0),  # 1 ft too deep
    ]


def test_progress_lines_when_not_a_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(progress, "LINE_PERIOD_S", 0.0)
    stream = io.StringIO()
    shown = Progress(60.0, stream=stream)
    for msg in _telemetry():
        shown.on_mavlink(msg)
    shown.update()
    line = stream.getvalue()
    assert line.startswith("hil: t = 12.0 s")
    assert "depth 20.0 ft" in line and "err +1.00 ft" in line and "ALT_HOLD armed" in line


def test_progress_bar_on_a_terminal_and_nothing_when_quiet() -> None:
    bar, quiet = io.StringIO(), io.StringIO()
    for stream, is_quiet in ((bar, False), (quiet, True)):
        shown = Progress(60.0, stream=stream, bar=True, quiet=is_quiet)
        for msg in _telemetry():
            shown.on_mavlink(msg)
        shown.update()
        shown.close()
    assert "12/60 s sim" in bar.getvalue() and "ALT_HOLD armed" in bar.getvalue()
    assert quiet.getvalue() == ""
