"""Rerun recordings (.rrd) of packings: the scene once, then poses and metrics over time.

Layout of a recording (rerun-sdk 0.41):

* ``/packing`` (static): z-up view coordinates; the scene is the z = 0 plane of a 3D view seen from
  above (rerun's 2D views cannot instance one shape at many poses; its 3D mesh visualiser can).
* ``/packing/box`` (static): the walls as a line strip.
* ``/packing/grains/type_K`` (static): grain type K's outline, once: a filled triangle mesh
  (``Mesh3D``) plus its boundary as points (``Points3D``). Per recorded frame the same entity gets
  one ``InstancePoses3D`` with a translation and a z-rotation quaternion per grain of that type, so
  the viewer draws every grain from the one outline and a 900-grain frame costs 900 poses
  (28 bytes each before compression), never the outlines again.
* ``/packing/rve`` (static, optional): the RVE circle.
* Physics layers (``physics_layers``, when `Recorder.log_frame` gets the pairs in contact):
  ``/packing/contacts`` the contact network, a segment between the centres of each pair, wider
  and brighter with the pair's overlap (`pair_overlaps`, the force stand-in);
  ``/packing/coordination`` a marker at each grain's centre coloured by its number of grain
  contacts (an annotation context names the classes; static labels give grain id and type on
  hover); ``/packing/rattlers`` grains with fewer than 2 grain contacts (walls not counted).
* ``/metrics/NAME``: one ``Scalars`` row per recorded frame (kinetic energy, contacts, ...), sent
  in columns (`METRIC_FLUSH_ROWS` rows a chunk, the rest on close) rather than a chunk per scalar,
  with a static ``SeriesLines`` name that carries the unit (`METRIC_UNITS`).
* ``/summary`` (static, optional): the result as markdown, a table of the main numbers then every
  field as JSON.

Chunks: rows of one entity are merged by size (`file_batcher_config`), never by wall time, so a
frame costs its data and not a chunk's framing, and the file does not depend on machine speed.

Time lines: ``sim_time`` (a duration, s of simulated time) and ``step`` (a sequence) when given.
The wall-clock ``log_time`` time line is switched off, so a file depends only on what was logged.
The default blueprint is sent on `Recorder.close`, when the pile is known: the packing view looks
straight down (world y up) on the last recorded pile and the RVE (`camera_for`; not the whole
box, of which a settled pile fills a few per cent), beside the summary and one time-series view
per metric over the whole pour; the time panel opens on ``sim_time``, collapsed to its time bar
(the views get its room). The eye frames the pile for the view's shape in that layout (`VIEW_ASPECT`).

This module takes plain arrays: it does not import the simulator (data flows sim -> record).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

PALETTE = [
    (78, 121, 167),
    (242, 142, 43),
    (89, 161, 79),
    (225, 87, 89),
    (118, 183, 178),
    (237, 201, 72),
    (176, 122, 161),
    (255, 157, 167),
    (156, 117, 95),
    (186, 176, 172),
]
"""Fill colour of grain type k is PALETTE[k % 10] (RGB, 0-255)."""

DEFAULT_METRICS = ("kinetic_energy", "contacts")
"""Metrics that get their own time-series view in the default layout."""

METRIC_UNITS = {"kinetic_energy": "J/m", "contacts": "grain pairs", "elastic_energy": "J/m"}
"""Units shown in a metric's series and view names (energies per metre of depth: the scene is 2D)."""

EYE_FOV_Y = float(np.radians(55.0))
"""Vertical field of view of rerun's 3D eye (``Eye::DEFAULT_FOV_Y`` in re_view_spatial, 55 degrees):
the eye height that frames the pile follows from it."""

FRAME_MARGIN = 1.1
"""The packing view opens on the pile plus this much room (10 %) around it."""

VIEW_ASPECT = 1.25
"""Width / height of the packing view in the default layout on a 16:9 window (1.3 at 1600 x 900
with the time panel collapsed, as `benchmarks/review_screenshots.py` takes it), a little under:
the eye frames the pile for this shape, so a wide pile is not framed by its width as if the view
were square (which left a 100-grain pile a third of the view). A narrower view cuts the sides."""

CHUNK_BYTES = 1 << 20
"""Rows of one entity are merged into chunks of about this size (1 MiB, rerun's own default target)."""

METRIC_FLUSH_ROWS = 512
"""Metric rows held before they are written as one column chunk (`Recorder.log_frame` batches
them; the rest go out on `Recorder.close`): a chunk per scalar cost ~2 KiB of schema for 8 bytes."""

MAX_CLASS_CONTACTS = 6
"""Grains with this many contacts or more share the top coordination colour."""

COORDINATION_COLOURS = [
    (200, 30, 30),  # 0 contacts: a rattler
    (240, 120, 40),  # 1: a rattler
    (250, 210, 60),
    (150, 200, 80),
    (60, 170, 120),
    (40, 120, 170),
    (70, 50, 140),  # MAX_CLASS_CONTACTS or more
]
"""Colour of a grain's centre marker by its number of grain contacts (class id = min(count, 6))."""

SUMMARY_KEYS = (
    "phi", "Z", "Z_no_rattlers", "rattlers", "n_grains", "n_in_rve", "rve_diameter", "rve_inside",
    "steps", "sim_time_s", "at_rest", "stop_reason", "preset", "seed",
)
"""Fields of a result shown first, as a table, in the summary view (the whole result follows)."""


def _vertices_of(shape: Any) -> np.ndarray:
    """(V, 2) float64 outline of a `Grain`-like object (has ``.vertices``) or an array."""
    v = getattr(shape, "vertices", shape)
    v = np.asarray(v, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3:
        raise ValueError(f"an outline must be a (V >= 3, 2) array, got shape {v.shape}")
    return v


def triangulate(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangles covering a simple polygon (V, 2): vertices (V', 2) float64 and indices (T, 3) uint32.

    Constrained Delaunay (shapely >= 2.1), which is right for non-convex outlines too; with an
    older shapely, a fan from the centroid (right for star-shaped outlines, which grains mostly are).
    """
    import shapely

    v = np.asarray(vertices, dtype=np.float64)
    if hasattr(shapely, "constrained_delaunay_triangles"):
        tris = shapely.constrained_delaunay_triangles(shapely.Polygon(v))
        corners = np.array([np.asarray(t.exterior.coords)[:3] for t in tris.geoms])
        lookup = {(float(x), float(y)): i for i, (x, y) in enumerate(v)}
        try:
            idx = np.array(
                [[lookup[(float(x), float(y))] for x, y in tri] for tri in corners], dtype=np.uint32
            )
            return v, idx
        except KeyError:  # GEOS moved a vertex: fall back to a triangle soup
            return corners.reshape(-1, 2), np.arange(3 * len(corners), dtype=np.uint32).reshape(-1, 3)
    c = v.mean(axis=0)
    n = len(v)
    idx = np.c_[np.full(n, n), np.arange(n), (np.arange(n) + 1) % n].astype(np.uint32)
    return np.vstack([v, c]), idx


def _z_quaternions(angles: np.ndarray) -> np.ndarray:
    """(n, 4) float32 quaternions (x, y, z, w) of rotations by ``angles`` (n,) rad about z."""
    h = 0.5 * np.asarray(angles, dtype=np.float64)
    q = np.zeros((len(h), 4), dtype=np.float32)
    q[:, 2] = np.sin(h)
    q[:, 3] = np.cos(h)
    return q


def _entity_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]+", "_", str(name)).strip("_") or "metric"


def file_batcher_config() -> Any:
    """Rerun's chunk batcher set to merge rows by size alone (`CHUNK_BYTES`), never by wall time.

    Its default flushes on a wall-clock tick, so a pour that takes longer per frame than the tick
    wrote every frame's poses as their own chunk (~1.3 KiB of framing for a 40-grain frame's 1.1 KiB
    of poses) and the file depended on how fast the machine ran. A recording is a file, not a live
    view, so nothing is lost by waiting; ``close`` flushes the rest.
    """
    from datetime import timedelta

    import rerun as rr

    return rr.ChunkBatcherConfig(
        flush_tick=timedelta(days=365), flush_num_bytes=CHUNK_BYTES, flush_num_rows=2**62
    )


def placed_polygons(
    outlines: Sequence[np.ndarray], type_of_grain: np.ndarray, positions: np.ndarray, angles: np.ndarray
) -> np.ndarray:
    """Shapely polygons (n,) of every grain's outline (its type's, local frame) at its pose."""
    import shapely

    polys = []
    for k, p, a in zip(type_of_grain, positions, angles, strict=True):
        c, s = np.cos(a), np.sin(a)
        v = outlines[int(k)]
        polys.append(shapely.Polygon(np.c_[c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]] + p))
    return np.array(polys, dtype=object)


def pair_overlaps(polygons: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Overlap area (m,) m^2 of the exact outlines of each contacting pair (m, 2).

    A stand-in for the pair's normal force: the engine exposes the pairs in contact and each
    grain's net force (`Solver.contact_pairs`, `Solver.contact_forces`), not a force per pair;
    its normal law is a spring on the nodes' penetration, so a pair's force grows with how far
    the outlines overlap. Zero for a pair in contact within the engine's tolerance only.
    """
    import shapely

    if len(pairs) == 0:
        return np.zeros(0)
    return shapely.area(shapely.intersection(polygons[pairs[:, 0]], polygons[pairs[:, 1]]))


def metric_label(name: str) -> str:
    """A metric's display name with its unit: ``kinetic_energy`` -> ``kinetic energy (J/m)``."""
    key = _entity_name(name)
    unit = METRIC_UNITS.get(key)
    words = key.replace("_", " ")
    return f"{words} ({unit})" if unit else words


def pile_bounds(
    positions: np.ndarray, reach: np.ndarray, rve: tuple[Sequence[float], float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Lower-left and upper-right corners (2,) m of what a reviewer wants in view: every grain
    (centre +- its bounding radius ``reach`` (n,) m) and the RVE circle ``(centre, diameter)``."""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(reach, dtype=np.float64).reshape(-1, 1)
    lo, hi = (pos - r).min(axis=0), (pos + r).max(axis=0)
    if rve is not None:
        c, half = np.asarray(rve[0], dtype=np.float64), 0.5 * float(rve[1])
        lo, hi = np.minimum(lo, c - half), np.maximum(hi, c + half)
    return lo, hi


def camera_for(
    lo: Sequence[float], hi: Sequence[float], margin: float = FRAME_MARGIN, aspect: float = VIEW_ASPECT
) -> dict[str, list[float]]:
    """The 3D eye that looks straight down (y up on screen) on the rectangle [lo, hi] m of the
    z = 0 plane and frames it, with ``margin``, in a view ``aspect`` = width / height: ``{"position",
    "look_target", "eye_up"}``. A wider view only shows more on the sides, a narrower one less."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    centre = 0.5 * (lo + hi)
    width, height = hi - lo
    half = 0.5 * margin * max(float(height), float(width) / float(aspect))
    height = half / np.tan(0.5 * EYE_FOV_Y)
    return {
        "position": [float(centre[0]), float(centre[1]), float(height)],
        "look_target": [float(centre[0]), float(centre[1]), 0.0],
        "eye_up": [0.0, 1.0, 0.0],
    }


def camera_view_rect(position: Sequence[float], aspect: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Corners (2,) m of the part of the z = 0 plane a downward eye at ``position`` shows in a
    view ``aspect`` = width / height, with rerun's field of view (the inverse of `camera_for`)."""
    half_h = float(position[2]) * np.tan(0.5 * EYE_FOV_Y)
    half = np.array([aspect * half_h, half_h])
    c = np.asarray(position[:2], dtype=np.float64)
    return c - half, c + half


def summary_markdown(result: Mapping[str, Any]) -> str:
    """A result as markdown: the numbers a reviewer reads first as a table, then the whole JSON."""

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    rows = [f"| {k} | {cell(result[k])} |" for k in SUMMARY_KEYS if k in result]
    table = "| quantity | value |\n|---|---|\n" + "\n".join(rows) if rows else ""
    text = json.dumps(result, indent=2, default=float)
    return f"## Result\n\n{table}\n\n### All fields\n\n```json\n{text}\n```\n"


class Recorder:
    """Writes one .rrd file: `log_scene` once, `log_frame` as the run goes, then `close`.

    ``path``: output file (parent folders are created); ``stride``: `log_frame` records every
    ``stride``-th call (the first call always; ``force=True`` records regardless, e.g. the final
    state); ``metrics``: names that get a time-series view in the default layout (others are still
    recorded); ``application_id``: rerun's application id; ``physics_layers``: with the pairs in
    contact given to `log_frame`, draw the contact network, grains coloured by their number of
    contacts and the rattlers (about 40 bytes a grain and a frame; False keeps only the poses).
    Usable as a context manager.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        stride: int = 1,
        metrics: Sequence[str] = DEFAULT_METRICS,
        application_id: str = "warpgrain",
        physics_layers: bool = True,
    ) -> None:
        import uuid

        import rerun as rr

        if int(stride) < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.stride = int(stride)
        self.physics_layers = bool(physics_layers)
        self._outlines: list[np.ndarray] = []
        self.metrics = tuple(_entity_name(m) for m in metrics)
        self.frames = 0
        """Frames recorded so far."""
        self._calls = 0
        self._type_of_grain: np.ndarray | None = None
        self._members: list[np.ndarray] = []
        self._reach: np.ndarray | None = None  # (n,) m, each grain's bounding radius
        self._last_positions: np.ndarray | None = None
        self._box: tuple[float, float] | None = None
        self._box_origin = (0.0, 0.0)
        self._rve: tuple[Sequence[float], float] | None = None
        self._has_summary = False
        # name -> (sim_time s, step or None, value) rows not yet written (see METRIC_FLUSH_ROWS)
        self._metric_rows: dict[str, list[tuple[float, int | None, float]]] = {}
        self._rr = rr
        self._rec = rr.RecordingStream(
            application_id, recording_id=uuid.uuid4(), batcher_config=file_batcher_config()
        )
        self._rec.set_log_time_enabled(False)
        self._rec.save(str(self.path))
        self._closed = False

    # ----------------------------------------------------------------- scene (static)
    def log_scene(
        self,
        grain_types: Sequence[Any],
        type_of_grain: np.ndarray,
        box: tuple[float, float] | None = None,
        box_origin: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        """Log the static scene: each grain type's outline once, and the box.

        ``grain_types``: outlines (V_k, 2) m in each type's local frame, or objects with a
        ``.vertices`` array (such as `Grain`); ``type_of_grain`` (n,) int: the type of each grain;
        ``box`` (width, height) m of the open box whose floor's left end is at ``box_origin``.
        The default layout is sent on `close`, when the pile it frames is known.
        """
        rr = self._rr
        tog = np.asarray(type_of_grain, dtype=np.int64).reshape(-1)
        outlines = [_vertices_of(s) for s in grain_types]
        if len(tog) and (tog.min() < 0 or tog.max() >= len(outlines)):
            raise ValueError(f"type_of_grain must lie in [0, {len(outlines) - 1}]")
        self._type_of_grain = tog
        self._members = [np.flatnonzero(tog == k) for k in range(len(outlines))]
        self._reach = np.array([float(np.max(np.hypot(*v.T))) for v in outlines])[tog]
        self._outlines = outlines
        if self.physics_layers:
            self._log_physics_scene(tog)
        for name in self.metrics:
            self._rec.log(f"metrics/{name}", rr.SeriesLines(names=metric_label(name)), static=True)
        self._rec.log("packing", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for k, v in enumerate(outlines):
            pts, tri = triangulate(v)
            colour = PALETTE[k % len(PALETTE)]
            z = np.zeros((len(pts), 1), dtype=np.float32)
            # Lift the outline a hair above the fill so it is drawn on top of it.
            rim = np.c_[v, np.full(len(v), 1e-3 * float(np.ptp(v[:, 0])))].astype(np.float32)
            self._rec.log(
                f"packing/grains/type_{k}",
                rr.Mesh3D(
                    vertex_positions=np.hstack([pts.astype(np.float32), z]),
                    triangle_indices=tri,
                    albedo_factor=[*colour, 255],
                ),
                rr.Points3D(rim, radii=0.01 * float(np.ptp(v[:, 0])), colors=[40, 40, 40]),
                static=True,
            )
        if box is not None:
            w, h = float(box[0]), float(box[1])
            x0, y0 = float(box_origin[0]), float(box_origin[1])
            walls = np.array([[x0, y0 + h, 0], [x0, y0, 0], [x0 + w, y0, 0], [x0 + w, y0 + h, 0]], np.float32)
            # Thin against the pile, not the box: a wall is as wide as a few grains' outlines.
            self._rec.log(
                "packing/box", rr.LineStrips3D([walls], radii=0.1, colors=[20, 20, 20]), static=True
            )
            self._box, self._box_origin = (w, h), (x0, y0)

    def _log_physics_scene(self, tog: np.ndarray) -> None:
        """What the physics layers share across frames (static): legend, labels, marker sizes."""
        rr = self._rr
        legend = [
            rr.AnnotationInfo(id=c, label=f"{c}{'+' * (c == MAX_CLASS_CONTACTS)} contacts", color=col)
            for c, col in enumerate(COORDINATION_COLOURS)
        ]
        self._rec.log("packing/coordination", rr.AnnotationContext(legend), static=True)
        reach = self._reach if self._reach is not None else np.ones(len(tog))
        self._rec.log(
            "packing/coordination",
            rr.Points3D.from_fields(
                radii=0.3 * reach,
                labels=[f"grain {i}, type {int(k)}" for i, k in enumerate(tog)],
                show_labels=False,
            ),
            static=True,
        )

    def _log_physics(self, pos: np.ndarray, ang: np.ndarray, pairs: np.ndarray, label: bool) -> None:
        """Contact network, coordination colours and rattlers of one frame; ``label``: name each
        contact and its overlap for hovering (text is most of a frame's bytes: the final one only)."""
        rr = self._rr
        if self._type_of_grain is None or self._reach is None:
            raise RuntimeError("call log_scene before log_frame")
        n = len(pos)
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        degree = np.bincount(pairs.ravel(), minlength=n)
        lift = np.full((n, 1), 2e-3 * float(self._reach.mean()), dtype=np.float32)
        centres = np.hstack([pos.astype(np.float32), lift])
        self._rec.log(
            "packing/coordination",
            rr.Points3D.from_fields(
                positions=centres, class_ids=np.minimum(degree, MAX_CLASS_CONTACTS).astype(np.uint16)
            ),
        )
        rattlers = np.flatnonzero(degree < 2)
        self._rec.log(
            "packing/rattlers",
            rr.Points3D(
                centres[rattlers],
                radii=0.6 * self._reach[rattlers],
                colors=[COORDINATION_COLOURS[0]],
                labels=[f"rattler: grain {i}, {degree[i]} contacts" for i in rattlers] if label else None,
                show_labels=False if label else None,
            ),
        )
        overlap = pair_overlaps(placed_polygons(self._outlines, self._type_of_grain, pos, ang), pairs)
        top = float(overlap.max()) if len(overlap) and overlap.max() > 0 else 1.0
        share = np.sqrt(overlap / top)  # by sqrt: the small forces stay visible beside the large
        width = float(self._reach.mean()) * (0.03 + 0.12 * share)
        from matplotlib import colormaps

        colours = (colormaps["inferno"](0.15 + 0.7 * share)[:, :3] * 255).astype(np.uint8)
        self._rec.log(
            "packing/contacts",
            rr.LineStrips3D(
                centres[pairs] + np.float32(1e-3),  # (m, 2, 3): above the fill, under the markers
                radii=width.astype(np.float32),
                colors=colours,
                labels=[
                    f"grains {i}-{j}: overlap {a:.3g} m^2" for (i, j), a in zip(pairs, overlap, strict=True)
                ]
                if label
                else None,
                show_labels=False if label else None,
            ),
        )

    def view_bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Corners (2,) m the packing view frames: the last recorded pile and the RVE; the box
        before any frame; None without either."""
        if self._last_positions is not None and self._reach is not None:
            return pile_bounds(self._last_positions, self._reach, self._rve)
        if self._box is not None:
            o = np.asarray(self._box_origin, dtype=np.float64)
            return o, o + np.asarray(self._box, dtype=np.float64)
        return None

    def _send_blueprint(self) -> None:
        import rerun.blueprint as rrb

        bounds = self.view_bounds()
        eye = None if bounds is None else rrb.EyeControls3D(**camera_for(*bounds))
        whole_pour = rrb.VisibleTimeRange(
            "sim_time", start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
        )
        plots = [
            rrb.TimeSeriesView(origin=f"/metrics/{m}", name=metric_label(m), time_ranges=whole_pour)
            for m in self.metrics
        ]
        packing = rrb.Spatial3DView(origin="/packing", name="packing (final pile framed)", eye_controls=eye)
        side: list[Any] = []
        if self._has_summary:
            side.append(rrb.TextDocumentView(origin="/summary", name="summary"))
        side += plots
        layout = rrb.Horizontal(packing, rrb.Vertical(*side), column_shares=[3, 2]) if side else packing
        self._rec.send_blueprint(
            rrb.Blueprint(
                layout, rrb.TimePanel(timeline="sim_time", state="collapsed"), collapse_panels=True
            ),
            make_active=True,
            make_default=True,
        )

    def log_rve(self, center: Sequence[float], diameter: float, segments: int = 256) -> None:
        """Log the RVE circle (static): ``center`` (2,) m, ``diameter`` m."""
        rr = self._rr
        th = np.linspace(0.0, 2.0 * np.pi, segments + 1)
        r = 0.5 * float(diameter)
        self._rve = ((float(center[0]), float(center[1])), float(diameter))
        ring = np.c_[center[0] + r * np.cos(th), center[1] + r * np.sin(th), np.full_like(th, 0.01)]
        self._rec.log(
            "packing/rve",
            rr.LineStrips3D([ring.astype(np.float32)], radii=0.1, colors=[30, 90, 220]),
            static=True,
        )

    def log_summary(self, result: Mapping[str, Any]) -> None:
        """Log a result dict (JSON-serialisable) as a static markdown document at ``/summary``: a
        table of the main numbers, then every field as JSON (`summary_markdown`)."""
        rr = self._rr
        doc = rr.TextDocument(summary_markdown(result), media_type=rr.MediaType.MARKDOWN)
        self._rec.log("summary", doc, static=True)
        self._has_summary = True

    # ----------------------------------------------------------------- frames (temporal)
    def log_frame(
        self,
        t: float,
        positions: np.ndarray,
        angles: np.ndarray,
        metrics: Mapping[str, float] | None = None,
        step: int | None = None,
        force: bool = False,
        pairs: np.ndarray | None = None,
    ) -> bool:
        """Record the grains' poses and scalar metrics at simulated time ``t`` (s).

        ``positions`` (n, 2) m and ``angles`` (n,) rad per grain; ``metrics`` name -> value;
        ``step`` the solver step (a second time line); ``pairs`` (m, 2) int: grain pairs in
        contact now (`Solver.contact_pairs`), drawn as the physics layers when those are on
        (with a hover label per contact on ``force``d frames, such as the final state).
        Returns whether this call was recorded (every ``stride``-th call, the first, or
        ``force``). Needs `log_scene` first.
        """
        if self._type_of_grain is None:
            raise RuntimeError("call log_scene before log_frame")
        call = self._calls
        self._calls += 1
        if not force and call % self.stride != 0:
            return False
        rr = self._rr
        pos = np.asarray(positions, dtype=np.float32).reshape(-1, 2)
        ang = np.asarray(angles, dtype=np.float64).reshape(-1)
        if len(pos) != len(self._type_of_grain) or len(ang) != len(pos):
            raise ValueError(
                f"frame has {len(pos)} positions and {len(ang)} angles for {len(self._type_of_grain)} grains"
            )
        self._last_positions = pos.astype(np.float64)
        self._rec.set_time("sim_time", duration=float(t))
        if step is not None:
            self._rec.set_time("step", sequence=int(step))
        quat = _z_quaternions(ang)
        for k, idx in enumerate(self._members):
            if len(idx) == 0:
                continue
            trans = np.zeros((len(idx), 3), dtype=np.float32)
            trans[:, :2] = pos[idx]
            self._rec.log(
                f"packing/grains/type_{k}", rr.InstancePoses3D(translations=trans, quaternions=quat[idx])
            )
        if pairs is not None and self.physics_layers:
            self._log_physics(pos, ang, pairs, label=force)
        for name, value in (metrics or {}).items():
            rows = self._metric_rows.setdefault(_entity_name(name), [])
            rows.append((float(t), None if step is None else int(step), float(value)))
            if len(rows) >= METRIC_FLUSH_ROWS:
                self._flush_metric(_entity_name(name))
        self.frames += 1
        return True

    def _flush_metric(self, name: str) -> None:
        """Write the held rows of metric ``name`` as one chunk (`rerun.send_columns`)."""
        rows = self._metric_rows.pop(name, [])
        if not rows:
            return
        rr = self._rr
        times = np.array([r[0] for r in rows], dtype=np.float64)
        indexes = [rr.TimeColumn("sim_time", duration=times)]
        if all(r[1] is not None for r in rows):
            indexes.append(rr.TimeColumn("step", sequence=np.array([r[1] for r in rows], dtype=np.int64)))
        values = np.array([r[2] for r in rows], dtype=np.float64)
        self._rec.send_columns(f"metrics/{name}", indexes=indexes, columns=rr.Scalars.columns(scalars=values))

    # ----------------------------------------------------------------- end
    def close(self) -> None:
        """Send the default layout (framing the last recorded pile), flush and finish the file
        (writes rerun's footer). Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        for name in list(self._metric_rows):
            self._flush_metric(name)
        self._send_blueprint()
        self._rec.flush()
        self._rec.disconnect()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# =============================================================================== reading back
def read_recording(path: str | os.PathLike) -> dict[str, Any]:
    """Summarise an .rrd with rerun's own reader (`rerun.chunk.RrdReader`).

    Returns ``{"entities": {path: {"static_rows": int, "rows": int, "static_columns": [..],
    "columns": [..]}}, "timelines": [..], "blueprints": int}``: ``rows`` counts temporal rows (one
    per recorded frame for a pose or metric entity), ``static_rows`` static ones, and the column
    lists name the components seen in each (so one can check outlines were never sent per frame).
    """
    import rerun as rr

    reader = rr.chunk.RrdReader(str(path))
    entities: dict[str, dict[str, Any]] = {}
    timelines: set[str] = set()
    for chunk in reader.store().stream():
        e = entities.setdefault(
            str(chunk.entity_path), {"static_rows": 0, "rows": 0, "static_columns": set(), "columns": set()}
        )
        kind = "static_" if chunk.is_static else ""
        e[kind + "rows"] += int(chunk.num_rows)
        e[kind + "columns"].update(c for c in chunk.to_record_batch().schema.names if ":" in c)
        timelines.update(chunk.timeline_names)
    for e in entities.values():
        e["columns"] = sorted(e["columns"])
        e["static_columns"] = sorted(e["static_columns"])
    return {"entities": entities, "timelines": sorted(timelines), "blueprints": len(reader.blueprints())}


def read_poses(path: str | os.PathLike, grain_type: int = 0) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """The recorded poses of one grain type, read back with rerun's reader, in time order.

    Returns a list of (sim_time s, translations (m, 2) float32, angles (m,) float64 rad).
    """
    import rerun as rr

    entity = f"/packing/grains/type_{grain_type}"
    frames: list[tuple[float, np.ndarray, np.ndarray]] = []
    for chunk in rr.chunk.RrdReader(str(path)).store().stream():
        if str(chunk.entity_path) != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        # Durations are int64 nanoseconds; cast rather than go through datetime.timedelta (us).
        t_col = batch.column(names.index("sim_time")).cast("int64").to_numpy() * 1e-9
        tr = batch.column(names.index("InstancePoses3D:translations")).to_pylist()
        qu = batch.column(names.index("InstancePoses3D:quaternions")).to_pylist()
        for seconds, trans, quat in zip(t_col, tr, qu, strict=True):
            xy = np.array(trans, dtype=np.float32).reshape(-1, 3)[:, :2]
            q = np.array(quat, dtype=np.float64).reshape(-1, 4)
            frames.append((float(seconds), xy, 2.0 * np.arctan2(q[:, 2], q[:, 3])))
    frames.sort(key=lambda f: f[0])
    return frames


def read_metric(path: str | os.PathLike, name: str) -> tuple[np.ndarray, np.ndarray]:
    """One recorded metric read back with rerun's reader: sim times (k,) s and values (k,), in time order."""
    import rerun as rr

    entity = f"/metrics/{_entity_name(name)}"
    ts, vs = [], []
    for chunk in rr.chunk.RrdReader(str(path)).store().stream():
        if str(chunk.entity_path) != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        ts.append(batch.column(names.index("sim_time")).cast("int64").to_numpy() * 1e-9)
        vs.append(
            np.array([v[0] for v in batch.column(names.index("Scalars:scalars")).to_pylist()], dtype=float)
        )
    if not ts:
        return np.zeros(0), np.zeros(0)
    t, v = np.concatenate(ts), np.concatenate(vs)
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def read_component(
    path: str | os.PathLike, entity: str, component: str, timeline: str | None = None
) -> list[tuple[int | None, Any]]:
    """Every logged value of one component of one entity, read back with rerun's reader.

    ``component`` as rerun names its columns (``"Points2D:positions"``); ``timeline``: the time
    line whose value (int: a sequence number, or nanoseconds for a duration) goes with each row;
    static rows come first with time None. Returns [(time, value as a Python object)], in time order.
    """
    import rerun as rr

    entity = "/" + entity.lstrip("/")
    static: list[tuple[int | None, Any]] = []
    rows: list[tuple[int | None, Any]] = []
    for chunk in rr.chunk.RrdReader(str(path)).store().stream():
        if str(chunk.entity_path) != entity:
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if component not in names:
            continue
        values = batch.column(names.index(component)).to_pylist()
        if chunk.is_static:
            static += [(None, v) for v in values]
            continue
        if timeline is None or timeline not in names:
            times: list[int | None] = [None] * len(values)
        else:
            times = batch.column(names.index(timeline)).cast("int64").to_pylist()
        rows += [(t, v) for t, v in zip(times, values, strict=True) if v is not None]
    rows.sort(key=lambda r: -1 if r[0] is None else r[0])
    return static + rows


def read_blueprint(path: str | os.PathLike) -> dict[str, Any]:
    """The default blueprint stored in an .rrd, read back: ``{"views": [{"class", "name", "origin",
    "properties": {component: value}}], "time_panel": {component: value}}``, where ``class`` is
    rerun's view class ("3D", "2D", "TimeSeries", "TextDocument", ...) and ``properties`` holds the
    view's settings by column name (e.g. ``"EyeControls3D:position"``, ``"VisualBounds2D:range"``)."""
    import rerun as rr

    reader = rr.chunk.RrdReader(str(path))
    by_entity: dict[str, dict[str, Any]] = {}
    for store in reader.blueprints():
        for chunk in reader.store(store=store).stream():
            batch = chunk.to_record_batch()
            entry = by_entity.setdefault(str(chunk.entity_path), {})
            for k, name in enumerate(batch.schema.names):
                values = [v for v in batch.column(k).to_pylist() if v is not None] if ":" in name else []
                if values:  # the last value written wins; a one-element list is unwrapped
                    last = values[-1]
                    entry[name] = last[0] if isinstance(last, list) and len(last) == 1 else last
    views = []
    for ent, comps in by_entity.items():
        if ent.startswith("/view/") and ent.count("/") == 2:
            props = {}
            for sub, sub_comps in by_entity.items():
                if sub.startswith(ent + "/"):
                    props.update(sub_comps)
            views.append(
                {
                    "class": comps.get("ViewBlueprint:class_identifier"),
                    "name": comps.get("ViewBlueprint:display_name"),
                    "origin": comps.get("ViewBlueprint:space_origin"),
                    "properties": props,
                }
            )
    return {"views": views, "time_panel": by_entity.get("/time_panel", {})}
