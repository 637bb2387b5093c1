"""A rerun recording (.rrd) of a search or grid run, on the timeline ``evaluation`` (0, 1, ...).

One 2D space, ``/search``, holds everything drawn over S, in the pixel frame of the surrogate image
(``image_res`` pixels a side over ``bounds``): x = z3 growing to the right, y = pixel row, row 0 at
z4's upper bound, so z4 grows upwards on screen. Rerun's 2D views put y down and cannot flip an
axis, so the points go to the image's pixels (`SearchRecorder.to_pixels`) rather than the image to
the points; the image and every point then land at the same place by construction.

Entities:
- ``search/surrogate/mean``: the GP posterior mean over the bounds as a colour image (viridis,
  yellow = largest); ``search/surrogate/range`` (text) gives the colour scale.
- ``search/points`` every valid point so far, coloured by objective value (darkened viridis, so
  the labels stay readable) and labelled ``#i objective value``; ``search/invalid`` points whose
  decode failed (red); ``search/latest`` (magenta ring, visible on light and dark backgrounds;
  labelled ``#i`` only when invalid, a valid point has its own label); ``search/best`` (gold disc,
  unlabelled: a label there sat on the best point's own and made both unreadable).
- ``search/axes``: the bounds' frame with ticks and labels (``z3 ->``, ``z4 ^``, values), since a
  pixel-frame view has no axes of its own in S's units.
- ``search/grains``: each decoded grain's outline drawn at its point (when the evaluator gave it).
- ``evaluations`` (markdown): a row per evaluation with z, the value and a link to its packing
  recording, relative to the search recording's folder; each valid point also carries its label
  (``#i objective value``) and that path (``packing_recording``) for hovering.
- ``objective/value`` and ``objective/best`` scalars: each evaluation's value and the best so far.
- ``description`` (text). A default blueprint frames the search view on the bounds beside the
  objective plot, on the ``evaluation`` timeline (time panel collapsed to its time bar).
"""

from __future__ import annotations

import contextlib
import os
from typing import Any

import numpy as np

APPLICATION_ID = "warpgrain_optimize"

DEFAULT_IMAGE_RES = 48
"""Pixels per side of the surrogate image, and so of the pixel frame points are drawn in."""

LATEST_COLOUR = (200, 0, 160)
"""Magenta: stands out on viridis, on the light and on the dark background (white did not)."""
BEST_COLOUR = (255, 190, 0)
POINT_SHADE = 0.6
"""Points are coloured by value in viridis darkened by this factor: rerun draws a point's label in
the point's colour on a light box (light theme), where the bright values, the ones that matter,
were yellow on grey and unreadable (seen in the web viewer, docs/review_search.png)."""
INVALID_COLOUR = (220, 40, 40)
AXES_COLOUR = (110, 110, 110)


def _colormap(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Viridis colours (N, 3) uint8 for ``values`` (N,) scaled from [lo, hi]."""
    from matplotlib import colormaps

    t = np.zeros_like(values) if hi <= lo else (values - lo) / (hi - lo)
    rgba = colormaps["viridis"](np.clip(t, 0.0, 1.0))
    return (rgba[..., :3] * 255).astype(np.uint8)


def axis_ticks(lo: float, hi: float) -> np.ndarray:
    """Tick values over [lo, hi]: whole numbers at a step that gives 3 to 9 ticks (S spans <= 8)."""
    span = float(hi - lo)
    step = next((s for s in (0.25, 0.5, 1.0, 2.0, 4.0) if span / s <= 8.0), 8.0)
    first = np.ceil(lo / step - 1e-9) * step
    return np.arange(first, hi + 1e-9 * step, step)


class SearchRecorder:
    """Writes the recording of one run to ``path``. ``bounds`` (2, 2) are the axes of S shown;
    ``image_res`` the pixels per side of the surrogate image (the frame every point is drawn in)."""

    def __init__(
        self,
        path: str,
        bounds: np.ndarray,
        objective: str,
        recording_id: str | None = None,
        image_res: int = DEFAULT_IMAGE_RES,
    ) -> None:
        import rerun as rr

        self.rr = rr
        self.path = path
        self.bounds = np.asarray(bounds, dtype=np.float64)
        self.objective = objective
        self.image_res = int(image_res)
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
        self.valid_labels: list[str] = []
        self.valid_links: list[str] = []
        self.invalid_z: list[list[float]] = []
        self.grain_strips: list[np.ndarray] = []
        self.table_rows: list[str] = []
        self._log_axes()
        self.rec.log(
            "description",
            rr.TextDocument(
                f"Search over S = (0, -4, z3, z4, 0, ...): objective {objective}. The search view "
                "draws z3 to the right and z4 up, over the GP posterior mean (yellow = largest). "
                "Gold disc: the best point so far; magenta ring: the latest; red: invalid decodes; "
                "white: each point's decoded grain. Hover a point for its value and packing.",
            ),
            static=True,
        )
        self._send_blueprint()

    def _log_axes(self) -> None:
        """The bounds' frame, tick marks and their values, and the axis names (static)."""
        rr = self.rr
        b = self.bounds
        corner_z = ([b[0, 0], b[1, 0]], [b[0, 1], b[1, 0]], [b[0, 1], b[1, 1]], [b[0, 0], b[1, 1]])
        corners = [self.to_pixels(z) for z in (*corner_z, corner_z[0])]
        tick = 0.02 * self.image_res
        strips, anchors, labels = [corners], [], []
        for v in axis_ticks(b[0, 0], b[0, 1]):  # along the bottom edge (z4 = lower bound)
            x, y = self.to_pixels([v, b[1, 0]])
            strips.append([[x, y], [x, y + tick]])
            anchors.append([x, y + 3.0 * tick])
            labels.append(f"{v:g}")
        for v in axis_ticks(b[1, 0], b[1, 1]):  # along the left edge (z3 = lower bound)
            x, y = self.to_pixels([b[0, 0], v])
            strips.append([[x - tick, y], [x, y]])
            anchors.append([x - 3.0 * tick, y])
            labels.append(f"{v:g}")
        x_mid, y_lo = self.to_pixels([0.5 * (b[0, 0] + b[0, 1]), b[1, 0]])
        x_lo, y_mid = self.to_pixels([b[0, 0], 0.5 * (b[1, 0] + b[1, 1])])
        anchors += [[x_mid, y_lo + 7.0 * tick], [x_lo - 7.0 * tick, y_mid]]
        labels += ["z3 \u2192", "z4 \u2191"]
        for space in ("search", "uncertainty"):
            self.rec.log(
                f"{space}/axes",
                rr.LineStrips2D(strips, colors=[AXES_COLOUR], radii=0.1, draw_order=5.0),
                rr.Points2D(anchors, labels=labels, radii=0.01, colors=[AXES_COLOUR], draw_order=5.0),
                static=True,
            )

    def visual_bounds(self) -> tuple[list[float], list[float]]:
        """x and y ranges (pixels) the search view opens on: the image and the axes' labels."""
        pad = 0.2 * self.image_res
        return [-pad, self.image_res + 0.5 * pad], [-0.5 * pad, self.image_res + pad]

    def _send_blueprint(self) -> None:
        import rerun.blueprint as rrb

        x_range, y_range = self.visual_bounds()
        search = rrb.Spatial2DView(
            origin="/search",
            name=f"search over S (z3 right, z4 up): {self.objective}",
            visual_bounds=rrb.VisualBounds2D(x_range=x_range, y_range=y_range),
        )
        uncertainty = rrb.Spatial2DView(
            origin="/uncertainty",
            name="surrogate uncertainty (posterior std; white dots: evaluated points)",
            visual_bounds=rrb.VisualBounds2D(x_range=x_range, y_range=y_range),
        )
        side = rrb.Vertical(
            rrb.TimeSeriesView(origin="/objective", name=f"{self.objective} per evaluation"),
            rrb.Horizontal(
                rrb.TextDocumentView(origin="/evaluations", name="evaluations and their packings"),
                uncertainty,
                column_shares=[3, 2],
            ),
            rrb.TextDocumentView(origin="/description", name="about"),
            row_shares=[2, 2, 1],
        )
        self.rec.send_blueprint(
            rrb.Blueprint(
                rrb.Horizontal(search, side, column_shares=[3, 2]),
                rrb.TimePanel(timeline="evaluation", state="collapsed"),
                collapse_panels=True,
            ),
            make_active=True,
            make_default=True,
        )

    def packing_link(self, rrd: str | None) -> str:
        """The path of a packing's recording relative to this recording's folder ("" for none), so
        a run folder can be moved or shared and ``rerun search.rrd packings/X.rrd`` still works."""
        if not rrd:
            return ""
        return os.path.relpath(os.path.abspath(rrd), os.path.dirname(os.path.abspath(self.path)))

    def grain_strip(self, z: list[float], vertices: Any) -> np.ndarray:
        """The decoded grain's outline (V, 2) m drawn at z's pixel, closed, a few pixels across;
        y negated since the view's y runs down (else every grain would be shown mirrored)."""
        v = np.asarray(vertices, dtype=np.float64)
        v = v - v.mean(axis=0)
        size = 0.045 * self.image_res / max(float(np.max(np.hypot(*v.T))), 1e-12)
        centre = np.array(self.to_pixels(z))
        strip = centre + size * np.c_[v[:, 0], -v[:, 1]]
        return np.vstack([strip, strip[:1]])

    def log_evaluation(
        self,
        i: int,
        entry: dict[str, Any],
        best: dict[str, Any] | None,
        vertices: Any = None,
    ) -> None:
        """Log evaluation ``i`` (a history entry with ``z``, ``valid``, ``value`` and ``rrd``, the
        packing's recording) and the best so far; ``vertices`` (V, 2): the decoded grain, drawn at
        the point."""
        rr = self.rr
        self.rec.set_time("evaluation", sequence=i)
        z = [float(entry["z"][0]), float(entry["z"][1])]
        link = self.packing_link(entry.get("rrd"))
        if entry.get("valid") and entry.get("value") is not None:
            value = float(entry["value"])
            self.valid_z.append(z)
            self.valid_v.append(value)
            self.valid_labels.append(f"#{i} {self.objective} {value:.4g}")
            self.valid_links.append(link)
            self.rec.log("objective/value", rr.Scalars([value]))
            shown = f"{value:.4g}"
        else:
            self.invalid_z.append(z)
            shown = "invalid: " + str(entry.get("reason") or "")[:60]
        packing = f"[{link}]({link})" if link else "-"
        self.table_rows.append(f"| {i} | {z[0]:.3f} | {z[1]:.3f} | {shown} | {packing} |")
        self.rec.log(
            "evaluations",
            rr.TextDocument(
                f"| # | z3 | z4 | {self.objective} | packing recording |\n|---|---|---|---|---|\n"
                + "\n".join(self.table_rows),
                media_type=rr.MediaType.MARKDOWN,
            ),
        )
        if vertices is not None and len(vertices) >= 3:
            self.grain_strips.append(self.grain_strip(z, vertices))
            self.rec.log(
                "search/grains",
                rr.LineStrips2D(self.grain_strips, colors=[(240, 240, 240)], radii=0.06, draw_order=18.0),
            )
        dot = 0.025 * self.image_res
        if self.valid_z:
            v = np.array(self.valid_v)
            self.rec.log(
                "search/points",
                rr.Points2D(
                    [self.to_pixels(p) for p in self.valid_z],
                    colors=(POINT_SHADE * _colormap(v, float(v.min()), float(v.max()))).astype(np.uint8),
                    radii=dot,
                    labels=self.valid_labels,
                    draw_order=20.0,
                ),
                rr.AnyValues(packing_recording=self.valid_links),
            )
        if self.invalid_z:
            self.rec.log(
                "search/invalid",
                rr.Points2D(
                    [self.to_pixels(p) for p in self.invalid_z],
                    colors=[INVALID_COLOUR],
                    radii=dot,
                    draw_order=20.0,
                ),
            )
        valid = bool(entry.get("valid")) and entry.get("value") is not None
        self.rec.log(
            "search/latest",
            rr.Points2D.from_fields(
                clear_unset=True,  # an earlier invalid point's label must not stay on a valid one
                positions=[self.to_pixels(z)],
                radii=2.0 * dot,
                colors=[LATEST_COLOUR],
                labels=None if valid else [f"#{i}"],
                draw_order=15.0,
            ),
        )
        if best is not None:
            self.rec.log("objective/best", rr.Scalars([float(best["value"])]))
            self.rec.log(
                "search/best",
                rr.Points2D(
                    [self.to_pixels(best["z"])],
                    radii=2.5 * dot,
                    colors=[BEST_COLOUR],
                    draw_order=10.0,
                ),
            )

    def log_surrogate(self, i: int, mean: np.ndarray, std: np.ndarray | None = None) -> None:
        """Log the surrogate mean (res, res) float64 on the grid of `surrogate_grid` at step ``i``
        (row j is z4_j, column k is z3_k; res must be ``image_res``), and its posterior standard
        deviation ``std`` (same layout, objective units) if given, as a grey image in the
        uncertainty view (black = certain, white = most uncertain) under the evaluated points."""
        rr = self.rr
        res = self.image_res
        mean = np.asarray(mean, dtype=np.float64)
        if mean.shape != (res, res) or (std is not None and np.shape(std) != (res, res)):
            raise ValueError(f"surrogate images must be {res} x {res}, got {mean.shape}")
        self.rec.set_time("evaluation", sequence=i)
        lo, hi = float(np.min(mean)), float(np.max(mean))
        # Row 0 of an image is its top: flip so z4 grows upwards.
        img = _colormap(mean[::-1].ravel(), lo, hi).reshape(res, res, 3)
        self.rec.log("search/surrogate/mean", rr.Image(img, draw_order=0.0))
        scale = f"colour scale: {lo:.5g} (dark) to {hi:.5g} (yellow)"
        if std is not None:
            sd = np.asarray(std, dtype=np.float64)[::-1]
            top = float(np.max(sd))
            grey = np.round(255.0 * sd / top).astype(np.uint8) if top > 0 else np.zeros_like(sd, np.uint8)
            self.rec.log("uncertainty/std", rr.Image(grey, color_model="L", draw_order=0.0))
            pts = [self.to_pixels(z) for z in self.valid_z + self.invalid_z]
            self.rec.log("uncertainty/points", rr.Points2D(pts, radii=0.8, colors=[(255, 255, 255)],
                                                           draw_order=10.0))
            scale += f"; posterior std 0 (black) to {top:.3g} (white)"
        self.rec.log("search/surrogate/range", rr.TextDocument(scale))

    def to_pixels(self, z: Any, res: int | None = None) -> list[float]:
        """Position (x right, y down) in the search view of the point z = (z3, z4): the centre of
        the image pixel whose grid node (`surrogate_grid`) is z, in a res x res image of the bounds."""
        res = self.image_res if res is None else int(res)
        b = self.bounds
        x = (float(z[0]) - b[0, 0]) / (b[0, 1] - b[0, 0]) * (res - 1) + 0.5
        y = (b[1, 1] - float(z[1])) / (b[1, 1] - b[1, 0]) * (res - 1) + 0.5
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
