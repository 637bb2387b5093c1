"""A rerun recording (.rrd) of a search or grid run, on the timeline ``evaluation`` (0, 1, ...).

Entities:
- ``search/points`` every valid point so far in S coordinates (z3, z4), coloured by objective value;
  ``search/invalid`` points whose decode failed (red); ``search/latest``; ``search/best`` (gold).
- ``objective/value`` and ``objective/best`` scalars: each evaluation's value and the best so far.
- ``surrogate/mean``: the GP posterior mean over the bounds as a colour image (z4 up), with
  ``surrogate/points`` drawn over it in pixel coordinates; ``surrogate/range`` gives the colour scale.
"""

from __future__ import annotations

import contextlib
import os
from typing import Any

import numpy as np

APPLICATION_ID = "warpgrain_optimize"


def _colormap(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Viridis colours (N, 3) uint8 for ``values`` (N,) scaled from [lo, hi]."""
    from matplotlib import colormaps

    t = np.zeros_like(values) if hi <= lo else (values - lo) / (hi - lo)
    rgba = colormaps["viridis"](np.clip(t, 0.0, 1.0))
    return (rgba[..., :3] * 255).astype(np.uint8)


class SearchRecorder:
    """Writes the recording of one run to ``path``. ``bounds`` (2, 2) are the axes of S shown."""

    def __init__(
        self, path: str, bounds: np.ndarray, objective: str, recording_id: str | None = None
    ) -> None:
        import rerun as rr

        self.rr = rr
        self.path = path
        self.bounds = np.asarray(bounds, dtype=np.float64)
        self.objective = objective
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        # Write to a temporary file and move it into place on close: a killed run never leaves a
        # half-written recording under the final name.
        self._tmp = f"{path}.tmp{os.getpid()}"
        _remove_stale_tmp(path)
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        # No wall-clock timeline: the file then depends only on what the search did.
        with contextlib.suppress(AttributeError):
            self.rec.set_log_time_enabled(False)
        self.rec.save(self._tmp)
        self.valid_z: list[list[float]] = []
        self.valid_v: list[float] = []
        self.invalid_z: list[list[float]] = []
        b = self.bounds
        corners = [
            [b[0, 0], b[1, 0]],
            [b[0, 1], b[1, 0]],
            [b[0, 1], b[1, 1]],
            [b[0, 0], b[1, 1]],
            [b[0, 0], b[1, 0]],
        ]
        self.rec.log("search/bounds", rr.LineStrips2D([corners], colors=[[128, 128, 128]]), static=True)
        self.rec.log(
            "description",
            rr.TextDocument(
                f"Search over S = (0, -4, z3, z4, 0, ...): objective {objective}. Points are (z3, z4); "
                "surrogate/mean is the GP posterior mean (z3 to the right, z4 up).",
            ),
            static=True,
        )

    def log_evaluation(self, i: int, entry: dict[str, Any], best: dict[str, Any] | None) -> None:
        """Log evaluation ``i`` (a history entry with ``z``, ``valid``, ``value``) and the best so far."""
        rr = self.rr
        self.rec.set_time("evaluation", sequence=i)
        z = [float(entry["z"][0]), float(entry["z"][1])]
        if entry.get("valid") and entry.get("value") is not None:
            self.valid_z.append(z)
            self.valid_v.append(float(entry["value"]))
            self.rec.log("objective/value", rr.Scalars([float(entry["value"])]))
        else:
            self.invalid_z.append(z)
        if self.valid_z:
            v = np.array(self.valid_v)
            self.rec.log(
                "search/points",
                rr.Points2D(self.valid_z, colors=_colormap(v, float(v.min()), float(v.max())), radii=0.06),
            )
        if self.invalid_z:
            self.rec.log("search/invalid", rr.Points2D(self.invalid_z, colors=[[220, 40, 40]], radii=0.06))
        self.rec.log(
            "search/latest", rr.Points2D([z], radii=0.12, colors=[[255, 255, 255]], labels=[f"#{i}"])
        )
        if best is not None:
            self.rec.log("objective/best", rr.Scalars([float(best["value"])]))
            self.rec.log(
                "search/best",
                rr.Points2D(
                    [best["z"]], radii=0.15, colors=[[255, 200, 0]], labels=[f"best {best['value']:.4g}"]
                ),
            )

    def log_surrogate(self, i: int, mean: np.ndarray) -> None:
        """Log the surrogate mean (res, res) float64 on the grid of `surrogate_grid` at step ``i``."""
        rr = self.rr
        self.rec.set_time("evaluation", sequence=i)
        res = mean.shape[0]
        lo, hi = float(np.min(mean)), float(np.max(mean))
        # Row 0 of an image is its top: flip so z4 grows upwards.
        img = _colormap(mean[::-1].ravel(), lo, hi).reshape(res, res, 3)
        self.rec.log("surrogate/mean", rr.Image(img))
        self.rec.log(
            "surrogate/range", rr.TextDocument(f"colour scale: {lo:.5g} (dark) to {hi:.5g} (yellow)")
        )
        pts = [self.to_pixels(z, res) for z in self.valid_z + self.invalid_z]
        if pts:
            colors = [[255, 255, 255]] * len(self.valid_z) + [[220, 40, 40]] * len(self.invalid_z)
            self.rec.log("surrogate/points", rr.Points2D(pts, colors=colors, radii=0.8))

    def to_pixels(self, z: list[float], res: int) -> list[float]:
        """Pixel coordinates (x right, y down) of z in a res x res image of the bounds."""
        b = self.bounds
        x = (z[0] - b[0, 0]) / (b[0, 1] - b[0, 0]) * (res - 1) + 0.5
        y = (b[1, 1] - z[1]) / (b[1, 1] - b[1, 0]) * (res - 1) + 0.5
        return [float(x), float(y)]

    def abort(self) -> None:
        """Drop the unfinished recording (the run was interrupted; a rerun writes it whole)."""
        with contextlib.suppress(Exception):
            self.rec.flush()
        with contextlib.suppress(AttributeError):
            self.rec.disconnect()
        del self.rec
        with contextlib.suppress(FileNotFoundError):
            os.remove(self._tmp)

    def close(self) -> str:
        """Flush, close and move the recording into place; returns its path."""
        self.rec.flush()
        with contextlib.suppress(AttributeError):
            self.rec.disconnect()
        del self.rec
        os.replace(self._tmp, self.path)
        return self.path


def _remove_stale_tmp(path: str) -> None:
    """Delete ``path.tmpPID`` files left by killed runs (their PID no longer runs)."""
    folder, name = os.path.split(os.path.abspath(path))
    for f in os.listdir(folder):
        if not f.startswith(name + ".tmp"):
            continue
        pid = f[len(name) + 4 :]
        if not pid.isdigit():
            continue
        try:
            os.kill(int(pid), 0)  # signal 0: only asks whether the process exists
        except ProcessLookupError:
            with contextlib.suppress(FileNotFoundError):
                os.remove(os.path.join(folder, f))
        except PermissionError:
            pass  # someone else's live process


def surrogate_grid(bounds: np.ndarray, res: int) -> np.ndarray:
    """(res*res, 2) float64 points in row-major order, [j*res + i] = (z3_i, z4_j), over ``bounds``."""
    b = np.asarray(bounds, dtype=np.float64)
    z3 = np.linspace(b[0, 0], b[0, 1], res)
    z4 = np.linspace(b[1, 0], b[1, 1], res)
    g3, g4 = np.meshgrid(z3, z4)
    return np.column_stack([g3.ravel(), g4.ravel()])
