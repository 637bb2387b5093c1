"""`python -m optimize`: bad input gives one clear line and exit code 2; a stand-in run writes its files."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from optimize.__main__ import DEFAULT_REMEASURE, DEFAULT_REMEASURE_POINTS, main


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--objective", "volume"], "unknown objective 'volume'; choose one of phi, Z, mix"),
        (["--budget", "0"], "--budget must be an integer >= 1"),
        (["--budget", "-3"], "--budget must be an integer >= 1"),
        (["--budget", "ten"], "invalid int value"),
        (["--bounds=-5,4,-4,4"], "leave S's box [-4, 4]^2"),
        (["--bounds", "-5,4,-4,4"], "leave S's box [-4, 4]^2"),
        (["--bounds=-4,4,-4,9"], "leave S's box [-4, 4]^2"),
        (["--bounds=nan,4,-4,4"], "NaN"),
        (["--objective", "mix", "--weight", "nan"], "--weight must be a number in [0, 1]"),
        (["--objective", "mix", "--weight", "2"], "--weight must be a number in [0, 1]"),
        (["--n", "0"], "--n must be an integer >= 1"),
        (["--workers", "0"], "--workers must be an integer >= 1"),
        (["--batch", "0"], "--batch must be an integer >= 1"),
        (["--mode", "random"], "unknown --mode 'random'"),
        (["--t-max", "nan"], "--t-max must be a positive number"),
        (["--seed", "1.5"], "invalid int value"),
        (["--preset", "slow"], "unknown --preset 'slow'"),
        (["--weights", "/nonexistent/vae.pt"], "VAE bundle not found"),
        (["--frobnicate"], "unrecognized arguments: --frobnicate"),
        (["--remeasure", "-1"], "--remeasure must be an integer >= 0"),
        (["--remeasure", "two"], "invalid int value"),
        (["--remeasure-points", "0"], "--remeasure-points must be an integer >= 1"),
        (["--incumbent-pours", "0"], "--incumbent-pours must be an integer >= 1"),
        (["--stand-in", "--stand-in-noise", "nan"], "--stand-in-noise must be a number >= 0"),
        (["--stand-in", "--stand-in-noise", "-0.1"], "--stand-in-noise must be a number >= 0"),
    ],
)
def test_bad_input_is_one_line_on_stderr_and_exit_2(argv, match, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and match in lines[0], err
    assert not (tmp_path / "out").exists()  # nothing was started


def test_bad_input_from_the_shell_has_no_traceback():
    proc = subprocess.run(
        [sys.executable, "-m", "optimize", "--objective", "phi", "--budget", "0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == "error: --budget must be an integer >= 1, got 0"
    assert "Traceback" not in proc.stderr and proc.stdout == ""


def test_stand_in_run_writes_result_json_and_says_where_things_are(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["--stand-in", "--objective", "Z", "--budget", "7", "--workers", "1", "--no-progress"]
    main([*argv, "--out", str(out)])
    printed = capsys.readouterr().out
    res = json.loads((out / "result.json").read_text())
    assert res["objective"] == "Z" and res["evaluations"] == 7 == len(res["history"])
    assert len(res["best_z"]) == 2 and all(-4 <= v <= 4 for v in res["best_z"])
    assert str(out / "search.rrd") in printed and str(out / "result.json") in printed
    # the default re-measures the best; a noise-free stand-in repeats its value
    rm = res["remeasured"]
    assert [r["n"] for r in rm] == [DEFAULT_REMEASURE] * DEFAULT_REMEASURE_POINTS
    assert rm[0]["z"] == res["best_z"]
    assert res["best_value"] == rm[0]["mean"] and rm[0]["std"] == 0.0
    line = f"best Z = {res['best_value']:.4g} +- 0 (95 %; mean of {DEFAULT_REMEASURE} fresh-seed pours"
    assert line in printed
    # The same command again resumes: nothing is evaluated twice.
    main([*argv, "--out", str(out)])
    again = json.loads((out / "result.json").read_text())
    assert again["n_simulated"] == 0 and again["n_cached"] == 7 + DEFAULT_REMEASURE_POINTS * DEFAULT_REMEASURE
    assert [e["z"] for e in again["history"]] == [e["z"] for e in res["history"]]


def test_noisy_stand_in_run_prints_the_error_bar_and_the_noise(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["--stand-in", "--stand-in-noise", "0.01", "--budget", "8", "--remeasure", "3",
            "--remeasure-points", "2", "--workers", "1"]
    main([*argv, "--no-progress", "--out", str(out)])
    printed = capsys.readouterr().out
    res = json.loads((out / "result.json").read_text())
    best = res["best"]
    assert best["value_source"] == "remeasured" and best["remeasured"]["n"] == 3
    half = best["remeasured"]["ci95_half"]
    assert half > 0
    assert f"best phi = {best['value']:.4g} +- {half:.4g} (95 %; mean of 3 fresh-seed pours" in printed
    assert "pour-to-pour noise" in printed and "runner-up at" in printed
    assert res["evaluator"] == {"kind": "function", "name": "bump", "noise_std": 0.01, "seed": 0}
