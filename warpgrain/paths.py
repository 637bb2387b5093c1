"""Output paths: checked before any work, written atomically, nothing left behind on failure.

A command that is going to write FILE or into DIR asks `check_output_file` / `check_output_dir`
first, so a path it could never write (an existing folder where a file goes, a file where a folder
goes, a missing or read-only parent such as ``/proc``) is refused with one `UserError` line before
a pour or GA run is spent on it. `atomic_path` then writes the file under a temporary name in the
same folder and renames it into place, removing the temporary file if anything fails: every file
warpgrain writes goes through it (`write_text_atomic` for text, `write_json_atomic` for JSON,
`save_figure` for matplotlib figures), so a reader never meets a
half-written file and a failed write leaves the old one as it was.

A leaf module (standard library and `warpgrain.errors` only): every layer may use it.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from warpgrain.errors import UserError


def _probe_writable(folder: Path, option: str) -> None:
    # os.access is not enough: root passes it on /proc and on read-only bind mounts; creating (and
    # removing) a file is the only check that agrees with what the real write will meet.
    try:
        fd, probe = tempfile.mkstemp(prefix=".warpgrain-probe-", dir=folder)
    except OSError as err:
        raise UserError(f"{option}: cannot write in {folder} ({err.strerror or err})") from None
    os.close(fd)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(probe)


def check_output_file(path: str | os.PathLike, option: str = "--out", parents: bool = False) -> Path:
    """``path`` as a `Path` if a file can be written there (an existing file is replaced);
    `UserError` naming ``option`` otherwise. ``parents``: the writer creates missing folders
    (figures do), so a missing parent is fine if it can be created. Creates nothing."""
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{option} {p} is a folder; give a file path")
    parent = p.parent
    if parents and not parent.exists():
        check_output_dir(parent, option)
        return p
    if not parent.exists():
        raise UserError(f"{option}: output folder does not exist: {parent}")
    if not parent.is_dir():
        raise UserError(f"{option}: {parent} is not a folder")
    _probe_writable(parent, option)
    return p


def check_output_dir(path: str | os.PathLike, option: str = "--out") -> Path:
    """``path`` as a `Path` if it is, or can be created as, a writable folder; `UserError` naming
    ``option`` otherwise. Creates nothing (a later validation error must not leave an empty folder)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{option} {p} is a file, not a folder; give a folder path (created if missing)")
    existing = next((a for a in (p, *p.parents) if a.exists()), Path("."))
    if not existing.is_dir():
        raise UserError(f"{option}: {existing} is not a folder, so {p} cannot be created")
    _probe_writable(existing, option)
    return p


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success rename it onto ``path``, on any error
    remove it. The temporary name keeps the suffix, so writers that pick a format by extension
    (matplotlib, pyarrow) write the right one."""
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{p} is a folder; give a file path")
    tmp = p.with_name(f".{p.stem}.tmp{os.getpid()}{p.suffix}")
    try:
        yield tmp
        os.replace(tmp, p)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` through `atomic_path`, creating missing parent folders. Returns
    ``path`` as a `Path`."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(p) as tmp:
        tmp.write_text(text)
    return p


def write_json_atomic(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as JSON (indent 2) to ``path`` through `write_text_atomic`: never half-written,
    missing parent folders created. numpy scalars and arrays are written as numbers and lists; any
    other object JSON cannot hold raises `TypeError` before the file is touched. Returns ``path``
    as a `Path`."""
    import json

    return write_text_atomic(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    # numpy's scalars (np.generic) and arrays, recognised without importing numpy in this leaf:
    # ``.tolist()`` gives a scalar's Python value (as ``.item()``) and an array's nested lists.
    if type(o).__module__.partition(".")[0] == "numpy" and hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def save_figure(fig: Any, path: str | os.PathLike, **savefig_kwargs: Any) -> Path:
    """Save the matplotlib figure ``fig`` to ``path`` through `atomic_path` (missing parent folders
    are created; the format follows the suffix) and close it, also when saving fails, so a failed
    figure neither leaves a file behind nor keeps its memory. ``savefig_kwargs`` go to
    ``fig.savefig`` (e.g. ``dpi=130``). Returns ``path`` as a `Path`."""
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(p) as tmp:
            fig.savefig(tmp, **savefig_kwargs)
    finally:
        import matplotlib.pyplot as plt  # only here: this module imports nothing heavy

        plt.close(fig)
    return p
