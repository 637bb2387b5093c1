"""Warp's native CUDA-driver notice is dropped on CPU runs, and nothing else is (issue 18 item 5)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from warpgrain.errors import UserError
from warpgrain.warp_runtime import CUDA_DRIVER_NOTICE, _replay, check_device, wants_cuda

ROOT = Path(__file__).resolve().parents[1]
BEAN = ROOT / "data" / "examples" / "bean.csv"


def test_replay_drops_only_the_driver_notice(capsys) -> None:
    real_error = "Warp CUDA error: Warp requires CUDA driver 12.0 or higher\nsomething else\n"
    _replay(f"{CUDA_DRIVER_NOTICE} GPU execution will not be available.\n{real_error}")
    assert capsys.readouterr().err == real_error


def test_device_names() -> None:
    assert check_device("cpu") == "cpu" and check_device(" CPU ") == "cpu"
    assert wants_cuda("cuda:1") and wants_cuda("CUDA") and not wants_cuda("cpu") and not wants_cuda(None)
    for bad in ("gpu", "cuda:", "cuda:x", ""):
        with pytest.raises(UserError, match="--device must be cpu, cuda or cuda:N"):
            check_device(bad)


def test_a_cpu_pour_and_its_workers_print_no_driver_notice(tmp_path: Path) -> None:
    """Two repeats on two workers: the parent and both spawned workers start Warp."""
    argv = ["pluviate", "--shape", str(BEAN), "--n", "10", "--preset", "fast", "--t-max", "0.1",
            "--repeats", "2", "--workers", "2", "--no-record", "--no-progress", "--out", "p"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-m", "warpgrain.cli", *argv], cwd=tmp_path, capture_output=True,
                       text=True, timeout=300, env=env)
    assert p.returncode == 0, p.stderr
    assert "CUDA driver" not in p.stderr, p.stderr
