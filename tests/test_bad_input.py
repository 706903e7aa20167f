"""Bad files and URLs on the command line: one-line errors naming the file and the key, and
a rerun server that never answers costs a warning, not the run or its summary."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from hil.config import ConfigError
from hil.scenario import load_scenario
from tools.live import LiveSinkError, RerunNotAnsweringError, check_answers, check_connect_url

REPO = Path(__file__).resolve().parents[1]
SHORT_RUN = 'name = "short"\n[run]\nduration_s = 2.0\nrate_hz = 50.0\nsettle_s = 0.0\n'


def _hil(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hil", "run", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


def test_a_pretrim_sea_state_out_of_range_is_one_line_naming_file_and_key(
    tmp_path: Path,
) -> None:
    path = tmp_path / "trim.toml"
    path.write_text(SHORT_RUN + "pretrim = true\n[autopilot.core.trim]\nsea_state = 42\n")
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    assert str(path) in str(err.value) and "[autopilot.core.trim] sea_state = 42" in str(err.value)
    done = _hil(str(path), "--out", str(tmp_path / "out"))
    assert done.returncode == 1 and "Traceback" not in done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and "sea_state = 42" in lines[0]


@pytest.mark.parametrize(
    ("table", "key"),
    [("[plant]", "bogus_key"), ("[plant.sensors]", "bogus_rate"), ("[autopilot.core]", "bogus")],
)
def test_a_process_key_that_does_not_exist_is_refused_before_anything_starts(
    tmp_path: Path, table: str, key: str
) -> None:
    path = tmp_path / "bad_key.toml"
    path.write_text(SHORT_RUN + f"{table}\n{key} = 1\n")
    out = tmp_path / "out"
    done = _hil(str(path), "--out", str(out))
    assert done.returncode == 1 and "Traceback" not in done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and repr(key) in lines[0], lines
    assert not out.exists()  # refused before the run's directory, hub or processes


@pytest.mark.parametrize(
    "url",
    [
        "rerun+http://localhost\\@127.0.0.1:9876/proxy",  # rerun's parser raised on this
        "rerun+http://127.0.0.1:9876/proxy\\",
        "rerun+http://127.0.0.1:9876/\\proxy",
        "rerun+http://127.0.0.1\\:9876/proxy",
        "rerun+http://user@127.0.0.1:9876/proxy",
        "rerun+http://127.0.0.1:9876/proxy?x=1",
        "rerun+http://127.0.0.1:9876/elsewhere",
    ],
)
def test_a_connect_url_other_than_the_exact_form_is_refused(url: str) -> None:
    with pytest.raises(LiveSinkError):
        check_connect_url(url)


def test_a_backslash_url_on_the_command_line_is_a_one_line_error(tmp_path: Path) -> None:
    url = "rerun+http://localhost\\@127.0.0.1:9876/proxy"
    done = _hil("scenarios/calm_hold.toml", "--out", str(tmp_path), "--rerun-connect", url)
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines() == [
        f"hil: error: rerun: expected rerun+http://127.0.0.1:PORT/proxy, got {url!r}"
    ]


def test_a_rerun_server_that_never_answers_is_a_warning_and_the_run_goes_on(
    tmp_path: Path,
) -> None:
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT_RUN + "[plant]\ninitial_depth_ft = 30.0\n")
    # Accepts connections (the kernel completes them) but never reads or answers.
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(8)
        url = f"rerun+http://127.0.0.1:{silent.getsockname()[1]}/proxy"
        with pytest.raises(RerunNotAnsweringError, match=r"within 0\.2 s"):
            check_answers(url, timeout_s=0.2)
        out = tmp_path / "out"
        done = _hil(str(scenario), "--out", str(out), "--rerun-connect", url)
    assert done.returncode == 0, done.stderr
    assert "hil: warning: no rerun viewer or server answered at" in done.stderr
    assert "running without the live view" in done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["exit_codes"] == {"plant_sim": 0, "autopilot": 0}
