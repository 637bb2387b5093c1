"""One vocabulary (issue 18, item 5): the same bad input gets the same one-line message from every
command that reads it, and the latent box is one rule for decoding and searching."""

from __future__ import annotations

import pytest
from cli_helpers import run_cli


@pytest.mark.parametrize(
    ("outline", "message"),
    [
        ("0,0\n2,2\n2,0\n0,2\n", "error: polygon self-intersects"),  # a bow-tie: zero signed area
        ("0,0\n1,1\n2,2\n", "error: polygon has zero area"),  # collinear
    ],
)
def test_every_command_that_reads_a_polygon_says_the_same_thing(monkeypatch, capsys, tmp_path, outline,
                                                                message):
    poly = tmp_path / "bad.csv"
    poly.write_text(outline)
    out = tmp_path / "out"
    answers = []
    for argv in (["describe", str(poly)],
                 ["pluviate", "--shape", str(poly), "--n", "10", "--out", str(out)],
                 ["vae", "encode", str(poly)]):
        code, _, err = run_cli(monkeypatch, capsys, *argv)
        assert code == 2 and err.count("\n") == 1, (argv, err)
        answers.append(err)
    assert all(a.startswith(message) for a in answers), answers
    assert len(set(answers)) == 1
    assert not out.exists()  # refused before anything was written


@pytest.mark.parametrize("argv", [["--z3", "100", "--z4", "0"], ["--z3", "nan", "--z4", "0"],
                                  ["--z", "0,-4,0,4.5"]])
def test_vae_decode_keeps_to_the_box_the_optimiser_searches(monkeypatch, capsys, argv):
    code, out, err = run_cli(monkeypatch, capsys, "vae", "decode", *argv)
    assert code == 2 and out == ""
    assert err.startswith("error: z_L must be finite with every component within [-4, 4]")


def test_vae_decode_accepts_the_corner_of_the_box(monkeypatch, capsys):
    code, out, _ = run_cli(monkeypatch, capsys, "vae", "decode", "--z3", "4", "--z4", "-4")
    assert code == 0 and '"z_L"' in out
