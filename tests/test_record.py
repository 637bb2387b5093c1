"""Rerun recordings: written by `Recorder`, read back with rerun's own reader (rerun.chunk)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from warpgrain.record import Recorder, read_poses, read_recording, triangulate
from warpgrain.shape import Grain


def c_shape() -> np.ndarray:
    """A non-convex 'C' outline (counter-clockwise)."""
    return np.array([[0, 0], [4, 0], [4, 1], [1, 1], [1, 3], [4, 3], [4, 4], [0, 4]], dtype=float)


def test_triangulation_covers_non_convex_outline() -> None:
    v = c_shape()
    pts, tri = triangulate(v)
    a, b, c = (pts[tri[:, k]] for k in range(3))
    area = 0.5 * np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]).sum()
    assert area == pytest.approx(shapely.Polygon(v).area, rel=1e-12)
    # No triangle sticks out into the C's mouth.
    centroids = (a + b + c) / 3.0
    assert all(shapely.Polygon(v).contains(shapely.Point(p)) for p in centroids)


def test_recording_reads_back(tmp_path) -> None:
    th = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    types = [Grain.from_polygon(np.c_[1.6 * np.cos(th), 1.0 * np.sin(th)]), Grain.from_polygon(c_shape())]
    n = 30
    tog = np.arange(n) % 2
    rng = np.random.default_rng(3)
    path = tmp_path / "sub" / "run.rrd"
    frames = []
    with Recorder(path, stride=3) as rec:
        rec.log_scene(types, tog, box=(20.0, 40.0))
        for call in range(10):  # calls 0, 3, 6, 9 are recorded
            pos, ang = rng.uniform(0, 20, (n, 2)), rng.uniform(-np.pi, np.pi, n)
            if rec.log_frame(
                0.1 * call, pos, ang, {"kinetic_energy": 10.0 - call, "contacts": call}, step=call
            ):
                frames.append((pos, ang))
        pos, ang = rng.uniform(0, 20, (n, 2)), rng.uniform(-np.pi, np.pi, n)
        assert rec.log_frame(1.5, pos, ang, {"kinetic_energy": 0.0, "contacts": 12}, step=15, force=True)
        frames.append((pos, ang))
        rec.log_rve((10.0, 5.0), 8.0)
        rec.log_summary({"phi": 0.8, "Z": 3.9})
    assert rec.frames == 5 == len(frames)
    rec.close()  # idempotent

    info = read_recording(path)
    ents = info["entities"]
    assert {
        "/packing",
        "/packing/box",
        "/packing/rve",
        "/summary",
        "/packing/grains/type_0",
        "/packing/grains/type_1",
        "/metrics/kinetic_energy",
        "/metrics/contacts",
    } <= set(ents)
    assert info["blueprints"] == 1
    assert {"sim_time", "step"} <= set(info["timelines"])
    for k in (0, 1):
        e = ents[f"/packing/grains/type_{k}"]
        # The outline is sent once, statically; frames carry poses only.
        assert e["static_rows"] == 1 and "Mesh3D:vertex_positions" in e["static_columns"]
        assert e["rows"] == 5
        assert e["columns"] == ["InstancePoses3D:quaternions", "InstancePoses3D:translations"]
    assert ents["/metrics/contacts"]["rows"] == 5
    assert ents["/packing/box"]["rows"] == 0 and ents["/packing/box"]["static_rows"] == 1

    got = read_poses(path, grain_type=1)
    assert [round(t, 6) for t, _, _ in got] == [0.0, 0.3, 0.6, 0.9, 1.5]
    for (_, xy, a), (pos, ang) in zip(got, frames, strict=True):
        assert np.allclose(xy, pos[tog == 1], atol=1e-5)
        assert np.allclose(np.angle(np.exp(1j * (a - ang[tog == 1]))), 0.0, atol=1e-6)


def test_900_grain_recording_stays_small(tmp_path) -> None:
    """Poses only per frame: 900 grains x 28 bytes before compression, whatever the outline size."""
    th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    types = [Grain.from_polygon(np.c_[1.5 * np.cos(th), 1.1 * np.sin(th)]) for _ in range(10)]
    n, n_frames = 900, 20
    tog = np.arange(n) % 10
    rng = np.random.default_rng(0)
    sizes = []
    for frames in (0, n_frames):
        path = tmp_path / f"big{frames}.rrd"
        with Recorder(path) as rec:
            rec.log_scene(types, tog, box=(108.0, 402.0))
            for f in range(frames):
                rec.log_frame(
                    f * 0.01, rng.uniform(0, 100, (n, 2)), rng.uniform(-3, 3, n), {"kinetic_energy": f}
                )
        sizes.append(path.stat().st_size)
    per_frame = (sizes[1] - sizes[0]) / n_frames
    assert per_frame < 28 * n  # translations (3 x f32) + quaternions (4 x f32), nothing else
    assert sizes[0] < 20 * 400 * 3 * 4 * len(types)  # the scene: a mesh and a rim per type, once


def test_recorder_checks_its_input(tmp_path) -> None:
    rec = Recorder(tmp_path / "x.rrd")
    with pytest.raises(RuntimeError, match="log_scene"):
        rec.log_frame(0.0, np.zeros((2, 2)), np.zeros(2))
    rec.log_scene([c_shape()], np.zeros(2, dtype=int))
    with pytest.raises(ValueError, match="grains"):
        rec.log_frame(0.0, np.zeros((3, 2)), np.zeros(3))
    rec.close()
    with pytest.raises(ValueError, match="stride"):
        Recorder(tmp_path / "y.rrd", stride=0)
