"""docs/architecture.md checked against the tree.

(a) Every file, folder and test named in its "Where to change what" table exists, and every name
    given in parentheses after a file (`solver.py` (`run`, `quiet`)) is defined in that file.
(b) The layer rule: every import in `warpgrain/` and `optimize/` (module- and function-level, and
    `importlib.import_module("...")` literals) goes to a leaf, to its own layer, or to a layer to
    its left that the table's "may import" column allows (directly or through a layer it names).
    The layer order and the column are read from the document, so the document and this test
    cannot drift apart. The known breaks of the rule are listed below and in the document; each is
    a strict expected failure, so removing such an import makes the test fail until its mark goes.
(c) No `_private` name (or `_module`) of one package is imported by another (issue 17).
"""

from __future__ import annotations

import ast
import re
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "architecture.md"

# Imports that break the rule today (importer file, imported unit): none. Keep in step with the
# document's list of known breaks (checked below); fix one by moving the import, then delete the
# entry. (The three of issue 17, measure/run.py -> record, measure/studies.py -> plots and
# optimize/grid.py -> plots, went with the experiment layer: docs/architecture.md.)
KNOWN_BREAKS: set[tuple[str, str]] = set()


def _section(title: str) -> str:
    text = DOC.read_text(encoding="utf-8")
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, flags=re.S | re.M)
    assert m, f"docs/architecture.md has no section '## {title}'"
    return m.group(1)


def _table_rows(section: str, header_start: str) -> list[list[str]]:
    lines = section.splitlines()
    start = next((i for i, ln in enumerate(lines) if ln.startswith(header_start)), None)
    assert start is not None, f"no table starting with {header_start!r}"
    rows = []
    for ln in lines[start + 2:]:
        if not ln.startswith("|"):
            break
        rows.append([c.strip() for c in ln.strip().strip("|").split("|")])
    return rows


# =========================================================================== (a) the table
def _resolve(token: str, dirs: list[Path]) -> list[Path]:
    """Files matching a path named in the table: as written, relative to a folder named before it
    in the same cell (or the folder of a file named before it: `packing.py`, `rve.py`), under
    warpgrain/, or (for a bare test file) under tests/."""
    bases = [ROOT, *dirs, ROOT / "warpgrain", ROOT / "tests"]
    for base in bases:
        hits = sorted(base.glob(token)) if "*" in token else [base / token]
        hits = [h for h in hits if h.exists()]
        if hits:
            return hits
    return []


def _defines(path: Path, name: str) -> bool:
    src = path.read_text(encoding="utf-8")
    pat = re.escape(name.rstrip("*")) + (r"\w*" if name.endswith("*") else r"\b")
    return re.search(rf"^\s*(?:def|class)\s+{pat}|^\s*{pat}\s*[:=]", src, flags=re.M) is not None


def _change_table() -> list[list[str]]:
    rows = _table_rows(_section("Where to change what"), "| to change |")
    assert len(rows) >= 20, f"the table has only {len(rows)} rows"
    return rows


def test_where_to_change_table_names_files_and_names_that_exist() -> None:
    missing: list[str] = []
    n_paths = 0
    for row in _change_table():
        assert len(row) == 3, row
        for cell in row[1:]:
            dirs: list[Path] = []
            # a path, optionally followed by a parenthesis of names it defines
            for m in re.finditer(r"`([^`\s]+)`(?:\s*\(([^)]*)\))?", cell):
                token, paren = m.group(1), m.group(2)
                if not ("/" in token or token.endswith((".py", ".md"))):
                    continue
                n_paths += 1
                hits = _resolve(token, dirs)
                if not hits:
                    missing.append(f"{row[0]!r}: {token} does not exist")
                    continue
                dirs.insert(0, hits[0] if hits[0].is_dir() else hits[0].parent)
                if paren and hits[0].is_file() and hits[0].suffix == ".py":
                    for name in re.findall(r"`([A-Za-z_][A-Za-z0-9_]*\*?)`", paren):
                        if not _defines(hits[0], name):
                            missing.append(f"{row[0]!r}: {token} defines no {name}")
    assert n_paths >= 40, f"only {n_paths} paths parsed: has the table's format changed?"
    assert not missing, "\n".join(missing)


def test_table_checker_catches_a_stale_row(tmp_path) -> None:
    """The checks above can fail: a renamed file and a renamed function are both reported."""
    assert _resolve("warpgrain/sim/solver.py", []) and not _resolve("warpgrain/sim/solvers.py", [])
    solver = ROOT / "warpgrain" / "sim" / "solver.py"
    assert _defines(solver, "plan_chunk") and not _defines(solver, "plan_chunks")
    kernels = ROOT / "warpgrain" / "sim" / "kernels.py"
    assert _defines(kernels, "pt_*") and not _defines(kernels, "qq_*")
    assert _resolve("test_sim_*.py", [])


# =========================================================================== (b) the layers
def _unit_of_path(rel: str) -> str:
    parts = rel.split("/")
    if len(parts) == 1:  # `plots.py` beside `warpgrain/record.py` in the table
        parts = ["warpgrain", *parts]
    if parts[0] == "optimize":
        return "optimize"
    if len(parts) == 2:  # warpgrain/<file>.py
        return "warpgrain" if parts[1] == "__init__.py" else parts[1].removesuffix(".py")
    return parts[1]


@cache
def _layers() -> tuple[tuple[str, ...], frozenset[str], dict[str, str]]:
    """(the units in flow order, the leaves, unit -> its "may import" cell)."""
    sec = _section("Layers and the one rule")
    flow_line = next(ln for ln in sec.splitlines() if ln.startswith("    ") and "->" in ln)
    order = tuple(u.strip() for step in flow_line.split("->") for u in step.split("|"))
    leaves: set[str] = set()
    may: dict[str, str] = {}
    for row in _table_rows(sec, "| layer |"):
        layer, package, _owns, allowed = row
        units = {_unit_of_path(p.rstrip("/") + ("" if p.endswith(".py") else "/x"))
                 for p in re.findall(r"`([^`]+)`", package)}
        for u in units:
            if layer == "leaves":
                leaves.add(u)
            else:
                assert u in order, f"layer {u!r} of the table is not in the flow line {flow_line!r}"
                may[u] = allowed
    assert set(order) == set(may), (order, sorted(may))
    return order, frozenset(leaves | {"warpgrain"}), may


@cache
def _allowed(unit: str) -> frozenset[str]:
    order, leaves, may = _layers()
    left = set(order[: order.index(unit)])
    cell = may[unit]
    if "everything to their left" in cell:
        return frozenset(left)
    named = {w for w in re.findall(r"[a-z_]+", re.sub(r"\([^)]*\)", "", cell)) if w in order}
    assert named <= left, f"{unit}: the table lets it import {sorted(named - left)}, to its right"
    out = set(named)
    for u in named:
        out |= _allowed(u)
    return frozenset(out)


def _imported_modules(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}:{node.lineno}: relative import"
            mod = node.module or ""
            out.append((node.lineno, mod))
            # `from warpgrain import sim` imports the layer sim
            out += [(node.lineno, f"{mod}.{a.name}") for a in node.names if mod == "warpgrain"]
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant)):
            out.append((node.lineno, str(node.args[0].value)))
    return out


def _target_unit(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] == "optimize":
        return "optimize"
    if parts[0] != "warpgrain":
        return None
    if len(parts) == 1:
        return "warpgrain"
    order, leaves, _ = _layers()
    return parts[1] if parts[1] in order or parts[1] in leaves else "warpgrain"


@cache
def _edges() -> dict[tuple[str, str], list[str]]:
    """(importer file, imported unit) -> 'file:line module' for every cross-unit import."""
    edges: dict[tuple[str, str], list[str]] = {}
    files = sorted((ROOT / "warpgrain").rglob("*.py")) + sorted((ROOT / "optimize").glob("*.py"))
    assert len(files) > 30
    for f in files:
        rel = f.relative_to(ROOT).as_posix()
        src = _unit_of_path(rel)
        for line, mod in _imported_modules(f):
            dst = _target_unit(mod)
            if dst is not None and dst != src:
                edges.setdefault((rel, dst), []).append(f"{rel}:{line} imports {mod}")
    return edges


def _check(rel: str, dst: str) -> None:
    order, leaves, _ = _layers()
    src = _unit_of_path(rel)
    where = _edges().get((rel, dst))
    if where is None:
        return
    if src in leaves:
        assert dst in leaves, f"leaf {src} imports {dst}: " + "; ".join(where)
        return
    if dst in leaves or dst in _allowed(src):
        return
    side = "to its right" if order.index(dst) > order.index(src) else "not in its 'may import'"
    raise AssertionError(f"layer {src} imports {dst} ({side}): " + "; ".join(where))


def _edge_params() -> list:
    keys = sorted(set(_edges()) | KNOWN_BREAKS)
    return [
        pytest.param(*k, id=f"{k[0]}->{k[1]}", marks=pytest.mark.xfail(
            strict=True, reason="known break of the layer rule (docs/architecture.md)"))
        if k in KNOWN_BREAKS else pytest.param(*k, id=f"{k[0]}->{k[1]}")
        for k in keys
    ]


@pytest.mark.parametrize(("importer", "unit"), _edge_params())
def test_import_follows_the_layer_rule(importer: str, unit: str) -> None:
    _check(importer, unit)


def test_the_rule_as_read_from_the_document() -> None:
    """The parsed rule says what the document says (so the checks above test something)."""
    order, leaves, _ = _layers()
    assert order[0] == "shape" and order.index("sim") < order.index("measure") < order.index("optimize")
    assert {"errors", "paths", "signals", "warp_runtime", "pool"} <= leaves
    assert _allowed("shape") == frozenset()
    assert _allowed("sim") == {"shape"}
    for upper in ("vae", "measure", "sweep", "optimize", "record", "plots", "cli"):
        assert upper not in _allowed("sim") and upper not in _allowed("shape")
    assert _allowed("measure") == {"shape"}  # pure functions of a packing: no engine, no experiment
    assert not {"sim", "clone", "vae", "record", "plots", "experiment"} & _allowed("measure")
    # the renderers know nothing of the layers that call them
    assert _allowed("record") == frozenset() and "vae" in _allowed("plots")
    assert not {"sim", "measure", "experiment", "sweep", "optimize"} & _allowed("plots")
    assert {"measure", "sim", "record", "plots"} <= _allowed("experiment")
    assert not {"sweep", "optimize", "cli"} & _allowed("experiment")
    assert {"experiment", "measure"} <= _allowed("sweep") and "sweep" in _allowed("optimize")
    assert set(order) - {"cli"} <= _allowed("cli")
    # a fabricated break is caught
    _edges()[("warpgrain/sim/model.py", "measure")] = ["(fabricated)"]
    try:
        with pytest.raises(AssertionError, match="to its right"):
            _check("warpgrain/sim/model.py", "measure")
    finally:
        del _edges()[("warpgrain/sim/model.py", "measure")]


def test_known_breaks_are_the_documented_ones() -> None:
    sec = _section("Layers and the one rule")
    documented = {
        (f, _target_unit(m))
        for f, m in re.findall(r"^- `([^`]+\.py)` imports `([^`]+)`", sec, flags=re.M)
    }
    assert documented == KNOWN_BREAKS


# =========================================================================== (c) private names
def _unit(path: Path) -> str:
    """The unit a file belongs to for the private-name rule: its subpackage of warpgrain
    (`sim`, `shape`, ...), `warpgrain` for a top-level module, or the top folder (`optimize`,
    `benchmarks`, `tests`)."""
    rel = path.relative_to(ROOT).parts
    return rel[1] if rel[0] == "warpgrain" and len(rel) > 2 else rel[0]


def _private_imports(source_text: str, me: str, label: str) -> list[str]:
    """`from warpgrain.X import _name` (or an import from a `_module`) in a file of unit ``me``
    from outside X's unit; ``label`` names the file in the messages."""
    out = []
    for node in ast.walk(ast.parse(source_text)):
        if not (isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("warpgrain")):
            continue
        parts = node.module.split(".")
        is_subpackage = len(parts) > 1 and (ROOT / "warpgrain" / parts[1]).is_dir()
        source = parts[1] if is_subpackage else "warpgrain"
        private_module = any(p.startswith("_") and not p.startswith("__") for p in parts[1:])
        for alias in node.names:
            private_name = alias.name.startswith("_") and not alias.name.startswith("__")
            if (private_name or private_module) and source != me:
                out.append(f"{label}:{node.lineno}: from {node.module} import {alias.name}")
    return out


def test_no_private_names_imported_across_packages() -> None:
    """A `_name` is a package's own business: `warpgrain`, `optimize` and `benchmarks` reach other
    packages through public names only (tests may test private helpers of the unit they test)."""
    files = [*(ROOT / "warpgrain").rglob("*.py"), *(ROOT / "optimize").rglob("*.py"),
             *(ROOT / "benchmarks").glob("*.py")]
    assert len(files) > 50
    found = [hit for f in files
             for hit in _private_imports(f.read_text(encoding="utf-8"), _unit(f), str(f.relative_to(ROOT)))]
    assert not found, "private names imported across packages:\n" + "\n".join(found)


def test_private_import_check_sees_a_cross_package_import() -> None:
    src = "from warpgrain.sim.kernels import _structs\nfrom warpgrain.shape import _kernels\n"
    assert _private_imports(src, "optimize", "x.py") == [
        "x.py:1: from warpgrain.sim.kernels import _structs", "x.py:2: from warpgrain.shape import _kernels"]
    assert _private_imports(src, "sim", "x.py") == ["x.py:2: from warpgrain.shape import _kernels"]
    assert _private_imports("from warpgrain import __version__\n", "sweep", "x.py") == []
