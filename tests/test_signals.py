"""`kill PID` (SIGTERM) cleans up as Ctrl-C does (issue 18 item 3): worker pools stopped, no
``*.tmpNNNN`` files, no store ``.lock``, no leaked semaphores, exit status 143 and one line saying
that the finished results are kept."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from warpgrain.signals import Terminated, exit_code

ROOT = Path(__file__).resolve().parents[1]
SHM = Path("/dev/shm")


def _leftovers(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                  if ".tmp" in p.name or p.suffix == ".lock")


def _semaphores() -> set[str]:
    return {p.name for p in SHM.iterdir() if p.name.startswith("sem.")} if SHM.is_dir() else set()


def _start_and_terminate(argv: list[str], cwd: Path, started: Path, timeout: float = 60.0) -> tuple[int, str]:
    """Run ``argv`` in ``cwd``, send SIGTERM once ``started`` exists, return (status, stderr)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, *argv], cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + timeout
    while not started.exists():
        assert proc.poll() is None, f"finished before the signal: {proc.stderr.read()}"
        assert time.monotonic() < deadline, "never started"
        time.sleep(0.2)
    time.sleep(1.0)  # into the work: pool started, files open
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    return proc.returncode, err


@pytest.mark.skipif(sys.platform != "linux", reason="POSIX signals and /dev/shm")
def test_sigterm_on_the_optimiser_leaves_no_temporary_file_lock_or_semaphore(tmp_path: Path) -> None:
    before = _semaphores()
    status, err = _start_and_terminate(
        ["-m", "optimize", "--stand-in", "--budget", "60", "--workers", "2", "--no-progress", "--out", "run"],
        tmp_path, tmp_path / "run" / "search_state.json",
    )
    assert status == 143, err
    assert err.strip().splitlines()[-1].startswith("interrupted; finished evaluations are stored"), err
    assert "leaked semaphore" not in err and "Traceback" not in err, err
    assert _leftovers(tmp_path) == []
    assert (tmp_path / "run" / "store.sqlite").is_file()  # what finished is kept, for the rerun
    assert _semaphores() <= before


@pytest.mark.skipif(sys.platform != "linux", reason="POSIX signals")
def test_sigterm_on_a_pour_exits_143_with_one_line_and_no_temporary_file(tmp_path: Path) -> None:
    bean = ROOT / "data" / "examples" / "bean.csv"
    status, err = _start_and_terminate(
        ["-m", "warpgrain.cli", "pluviate", "--shape", str(bean), "--n", "300", "--preset", "fast",
         "--no-progress", "--out", "pour"],
        tmp_path, tmp_path / "pour",
    )
    assert status == 143, err
    assert err.strip().splitlines() == [
        "interrupted; finished results are kept, rerun the same command to resume"
    ], err
    assert _leftovers(tmp_path) == []


def test_exit_codes_follow_the_shell() -> None:
    assert exit_code(KeyboardInterrupt()) == 130
    assert exit_code(Terminated()) == 143
    assert isinstance(Terminated(), KeyboardInterrupt)  # every Ctrl-C cleanup path runs for SIGTERM
