"""The in-process closed loop replayed through the code before and after issue 18's
plain-float per-tick path: the same dives agree to 1e-9 (relative to each quantity's
largest magnitude in the run).

Both paths run on every test run. The reference is the project as of ``REFERENCE``
(the last commit before the per-tick path left numpy; the sea's direct sum before the
phasor recurrence), exported from git into a temporary directory and run there in a
subprocess, on the cases of tests/replay_cases.py (copied in: that commit has no such
file). No frozen copy of the old modules lives in the tree, and no recorded result
that the old code can no longer regenerate. Without git or that commit (a source
archive) the test is skipped. A change meant to move the results moves ``REFERENCE``
to the commit that made it, with the reason in its message.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np
import pytest

from hil.inprocess import simulate
from tests import replay_cases
from vehicles.model_error import ErrorTerm, ModelError

# Long dives whose code faster tests cover: untraced under coverage (tests/conftest.py).
pytestmark = pytest.mark.untraced

REPO = Path(__file__).resolve().parents[1]
#: The code replayed as the reference (issue 18: before the per-tick path in floats).
REFERENCE = "9816689"
#: Agreement asked of every recorded quantity, relative to its largest magnitude.
REL_TOL = 1e-9


def _export(commit: str, dest: Path) -> Path:
    """The tree of ``commit`` under ``dest`` (git archive), or skip."""
    git = shutil.which("git")
    if git is None or not (REPO / ".git").exists():
        pytest.skip("no git checkout: the reference code cannot be exported")
    archive = dest / "ref.tar"
    done = subprocess.run(
        [git, "-C", str(REPO), "archive", "--format=tar", "-o", str(archive), commit],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        pytest.skip(f"commit {commit} is not in this repository: {done.stderr.strip()}")
    tree = dest / "ref"
    with tarfile.open(archive) as tar:
        tar.extractall(tree, filter="data")
    shutil.copy(REPO / "tests" / "replay_cases.py", tree / "tests" / "replay_cases.py")
    return tree


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> dict[str, np.ndarray]:
    """Every case recorded by the reference code, in a process of its own."""
    work = tmp_path_factory.mktemp("replay")
    tree = _export(REFERENCE, work)
    out = work / "reference.npz"
    subprocess.run(
        [sys.executable, "-m", "tests.replay_cases", str(out)],
        cwd=tree,
        env={**os.environ, "PYTHONPATH": str(tree)},
        check=True,
        timeout=600,
    )
    with np.load(out) as data:
        return {key: data[key] for key in data.files}


@pytest.mark.parametrize("case", list(replay_cases.CASES))
def test_the_dive_agrees_with_the_reference_code(
    reference: dict[str, np.ndarray], case: str
) -> None:
    new = replay_cases.record(case)
    for name, values in new.items():
        old = reference[f"{case}/{name}"]
        assert values.shape == old.shape, name
        rows = old.reshape(len(old), -1)
        scale = np.maximum(np.max(np.abs(rows), axis=0), 1e-300)
        worst = np.max(np.abs(values.reshape(rows.shape) - rows) / scale)
        assert worst <= REL_TOL, f"{case} {name}: {worst:.3g} of its largest magnitude"


def test_the_comparison_sees_a_change_of_one_part_in_a_million(
    reference: dict[str, np.ndarray],
) -> None:
    # The replay is only a guard if a small change in the loop shows: a model error of
    # one part in a million in one coefficient of the hull moves the dive beyond REL_TOL.
    error = ModelError.of({"Z_w": ErrorTerm(scale=1.0 + 1e-6)})
    spec = replay_cases.CASES["ss6_dive"]()
    perturbed = dataclasses.replace(spec, plant=dataclasses.replace(spec.plant, model_error=error))
    state = replay_cases.sampled(simulate(perturbed))["state"]
    old = reference["ss6_dive/state"]
    assert np.max(np.abs(state - old) / np.max(np.abs(old), axis=0)) > REL_TOL
