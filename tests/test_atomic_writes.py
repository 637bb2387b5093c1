"""Every file warpgrain writes goes through `warpgrain.paths.atomic_path` (issue 17): a write that
fails leaves the old file as it was and no temporary file, and no module renames files by hand."""

from __future__ import annotations

import ast
import json
import os
from pathlib import Path

import numpy as np
import pytest

from optimize.results import write_json
from warpgrain.paths import save_figure, write_json_atomic, write_text_atomic

ROOT = Path(__file__).resolve().parents[1]

# The only renames outside warpgrain/paths.py, each with why it is not `atomic_path`.
OWN_RENAMES = {
    "warpgrain/sweep/store.py": "a new store is linked into place exclusively (never replaces one)",
    "optimize/recording.py": "a recording streams into its temporary file for the whole search",
    "warpgrain/cli.py": "_export_points: being edited by the CLI's owner (issue 17, to do)",
}


def test_failing_text_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "summary.md"
    target.write_text("old\n")
    # A lone surrogate cannot be encoded: the write fails after the temporary file was opened.
    with pytest.raises(UnicodeEncodeError):
        write_text_atomic(target, "half written \udc80")
    assert target.read_text() == "old\n" and os.listdir(tmp_path) == ["summary.md"]
    assert write_text_atomic(tmp_path / "new" / "a.txt", "new\n") == tmp_path / "new" / "a.txt"
    assert (tmp_path / "new" / "a.txt").read_text() == "new\n" and os.listdir(tmp_path / "new") == ["a.txt"]


def test_json_writers_refuse_before_touching_anything(tmp_path: Path) -> None:
    target = tmp_path / "result.json"
    target.write_text('{"old": true}\n')
    with pytest.raises(TypeError):
        write_json_atomic(target, {"x": object()})
    with pytest.raises(ValueError):
        write_json(str(target), {"phi": float("nan")})  # the optimiser's results are strict JSON
    assert json.loads(target.read_text()) == {"old": True} and os.listdir(tmp_path) == ["result.json"]
    write_json_atomic(target, {"phi": np.float32(0.5), "z": np.arange(2)})
    assert json.loads(target.read_text()) == {"phi": 0.5, "z": [0, 1]}


def test_save_figure_failing_and_succeeding(tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    target = tmp_path / "fig.png"
    target.write_bytes(b"old")
    fig, ax = plt.subplots()
    ax.set_title(r"$\frac{1$")  # bad mathtext: fails while the figure is drawn for saving
    with pytest.raises(ValueError):
        save_figure(fig, target, dpi=50)
    assert not plt.fignum_exists(fig.number)  # closed even though saving failed
    assert target.read_bytes() == b"old" and os.listdir(tmp_path) == ["fig.png"]
    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    out = save_figure(fig, tmp_path / "sub" / "ok.png", dpi=50)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and os.listdir(out.parent) == ["ok.png"]
    assert not plt.fignum_exists(fig.number)


def test_no_module_renames_files_by_hand() -> None:
    """`os.replace` / `os.rename` / `Path.replace(...)` onto a target appear only in paths.py and the
    documented exceptions: a new hand-written tmp + rename would miss the clean-up on failure."""
    found = set()
    for folder in ("warpgrain", "optimize", "benchmarks"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            for node in ast.walk(ast.parse(path.read_text())):
                if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Attribute):
                    continue
                f = node.func
                renames = f.attr in ("replace", "rename")
                by_os = renames and isinstance(f.value, ast.Name) and f.value.id == "os"
                # a path's .replace(target) / .rename(target) (str.replace takes two arguments)
                by_path = renames and len(node.args) == 1 and not node.keywords
                if by_os or by_path:
                    found.add(rel)
    assert found - {"warpgrain/paths.py"} <= set(OWN_RENAMES), sorted(found)
