"""`warpgrain describe POLY.csv`: the JSON contract on the shipped examples, and one clear stderr
line with a non-zero exit (no traceback) for every kind of bad input.

Most cases run the real entry point `warpgrain.cli:main` in-process (the same code the console
script runs); one case runs the installed `warpgrain` command in a subprocess.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from cli_helpers import run_cli

EXAMPLES = Path(__file__).resolve().parents[1] / "data" / "examples"




@pytest.mark.parametrize(
    "name,expect",
    [
        # (R, C, A) each as (value, tolerance); None: not asserted. See test_descriptors for why.
        ("disk", ((1.0, 1e-3), (1.0, 1e-9), (1.0, 1e-6))),
        ("ellipse_A05", ((0.5, 0.02), (1.0, 1e-9), (0.5, 1e-6))),  # docs/architecture.md: R = b/a within 0.02
        ("rounded_rectangle", ((0.5, 0.075), (1.0, 1e-9), None)),
        ("square", ((0.0, 0.02), (1.0, 1e-9), (1.0, 1e-9))),
        ("c_shape", (None, (0.625, 0.01), None)),
        ("bean", (None, (0.977, 0.01), (0.39, 0.02))),
    ],
)
def test_describe_examples(monkeypatch, capsys, name, expect):
    code, out, err = run_cli(monkeypatch, capsys, "describe", str(EXAMPLES / f"{name}.csv"))
    assert code == 0, err
    d = json.loads(out)
    assert list(d)[:6] == ["R", "C", "A", "area", "r_max", "n_corners"]
    for key, e in zip("RCA", expect, strict=True):
        if e is not None:
            assert d[key] == pytest.approx(e[0], abs=e[1]), key
    assert d["area"] > 0 and d["r_max"] > 0 and isinstance(d["n_corners"], int)


def _write(tmp_path: Path, text: str) -> str:
    p = tmp_path / "poly.csv"
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize(
    "text,match",
    [
        (None, "not found"),
        ("0,0\n1,0\n", "at least 3"),
        ("0,0\n2,2\n2,0\n0,2\n", "self-intersects"),
        ("0,0\n1,nan\n1,1\n", "NaN"),
        ("0,0\n1,zero\n1,1\n", "not a number"),
        ("0,0\n1,1\n2,2\n", "collinear"),
        ("0,0,0\n1,0,0\n1,1,0\n", "expected 'x,y'"),
        ("", "no vertices"),
    ],
)
def test_bad_input_one_line_on_stderr(monkeypatch, capsys, tmp_path, text, match):
    path = str(tmp_path / "missing.csv") if text is None else _write(tmp_path, text)
    code, out, err = run_cli(monkeypatch, capsys, "describe", path)
    assert code != 0
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and match in lines[0], err
    assert "Traceback" not in err


def test_directory_instead_of_file(monkeypatch, capsys, tmp_path):
    code, _, err = run_cli(monkeypatch, capsys, "describe", str(tmp_path))
    assert code != 0 and err.count("\n") == 1 and "not a file" in err


def test_describe_subprocess_stderr_one_liner(tmp_path):
    exe = shutil.which("warpgrain") or str(Path(sys.executable).parent / "warpgrain")
    bad = _write(tmp_path, "0,0\n2,2\n2,0\n0,2\n")
    res = subprocess.run([exe, "describe", bad], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert res.stdout == ""
    assert res.stderr.count("\n") == 1 and res.stderr.startswith("error: polygon self-intersects")
    ok = subprocess.run(
        [exe, "describe", str(EXAMPLES / "ellipse_A05.csv")], capture_output=True, text=True, timeout=120
    )
    assert ok.returncode == 0 and json.loads(ok.stdout)["A"] == pytest.approx(0.5, abs=1e-6)
