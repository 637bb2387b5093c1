"""Starting Warp without the CUDA-driver notice on machines that have no GPU.

Warp's native library prints "Warp CUDA warning: Could not find or load the NVIDIA CUDA driver. GPU
execution will not be available." straight to file descriptor 2 while it initialises, on every
machine without a driver, whatever the Python side asks; Warp 1.20 has no setting or environment
variable that turns it off (``wp.config.log_level`` only governs the Python-side messages; the
notice comes from ``init_cuda_driver`` in ``native/cuda_util.cpp``). It landed in the stderr of
every command and every worker process.

`init_warp` initialises Warp once with descriptor 2 pointed at a temporary file, then writes back
everything Warp printed except that one notice, so real native errors (a driver that is too old,
a failed entry point) still reach the user. When the run asked for a CUDA device the notice is the
user's answer ("there is no GPU here") and is kept.

A leaf module: it imports Warp only when called, and of ours only `warpgrain.errors`.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile

from warpgrain.errors import UserError

CUDA_DRIVER_NOTICE = "Warp CUDA warning: Could not find or load the NVIDIA CUDA driver."
"""Start of the native notice that `init_warp` drops on CPU runs (the rest of the line varies)."""


def wants_cuda(device: str | None) -> bool:
    """True when ``device`` names a CUDA device ("cuda", "cuda:0", ...)."""
    return device is not None and str(device).strip().lower().startswith("cuda")


def init_warp(device: str | None = "cpu") -> None:
    """Initialise Warp once (later calls and Warp's own ``wp.init()`` are no-ops).

    ``device``: the device the run will use; for a CUDA device nothing is filtered. Python
    exceptions from ``wp.init`` propagate after descriptor 2 is restored.
    """
    import warp as wp

    if _initialised(wp):
        return
    if hasattr(wp, "LOG_WARNING"):
        wp.config.log_level = wp.LOG_WARNING  # Warp >= 1.12: no "initialized" banner on stdout
    if wants_cuda(device):
        wp.init()
        return
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as captured:
        try:
            os.dup2(captured.fileno(), 2)
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            captured.seek(0)
            _replay(captured.read().decode("utf-8", errors="replace"))


def _initialised(wp: object) -> bool:
    # warp keeps its runtime object on the private context module; if that moves, initialising
    # again through our path is still correct (wp.init() is idempotent), only the filter repeats.
    context = getattr(getattr(wp, "_src", None), "context", None)
    return getattr(context, "runtime", None) is not None


def _replay(text: str) -> None:
    """Write Warp's captured output back to stderr without the CUDA-driver notice."""
    kept = [line for line in text.splitlines(keepends=True) if not line.startswith(CUDA_DRIVER_NOTICE)]
    if kept:
        with contextlib.suppress(OSError, ValueError):  # stderr closed: nothing to tell anyone
            sys.stderr.write("".join(kept))
            sys.stderr.flush()


def check_device(device: str, option: str = "--device") -> str:
    """``device`` if Warp can run there ("cpu", "cuda", "cuda:N"); `UserError` naming ``option``
    otherwise, before any work (Warp itself would fail inside the first pour, or inside every
    worker). Checking a CUDA device starts Warp."""
    name = str(device).strip().lower()
    ordinal = name.partition(":")[2]
    if name != "cpu" and not (name == "cuda" or (name.startswith("cuda:") and ordinal.isdigit())):
        raise UserError(f"{option} must be cpu, cuda or cuda:N, got {device!r}")
    if name == "cpu":
        return name
    # Started as for the CPU: where no driver loads, the error below says so in one line instead
    # of Warp's notice beside it; a driver that loads but fails still prints its own errors.
    init_warp("cpu")
    import warp as wp

    count = wp.get_cuda_device_count()
    if count == 0:
        raise UserError(f"{option} {device}: Warp finds no CUDA device on this machine; use {option} cpu")
    if ordinal and int(ordinal) >= count:
        raise UserError(f"{option} {device}: this machine has {count} CUDA device(s), cuda:0 to "
                        f"cuda:{count - 1}")
    return name
