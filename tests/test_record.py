"""Rerun recordings: written by `Recorder`, read back with rerun's own reader (rerun.chunk)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely

from warpgrain.record import (
    VIEW_ASPECT,
    Recorder,
    camera_view_rect,
    read_blueprint,
    read_component,
    read_metric,
    read_poses,
    read_recording,
    triangulate,
)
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


def settled_pile(tmp_path, with_summary: bool = True):
    """A recording of a 'pour' that ends in a 60-grain pile on the floor of the paper's box."""
    th = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    outline = np.c_[1.6 * np.cos(th), 1.0 * np.sin(th)]
    n = 60
    rng = np.random.default_rng(1)
    gas = np.c_[rng.uniform(2, 106, n), rng.uniform(100, 400, n)]  # spread over the whole box
    pile = np.c_[20.0 + 3.2 * (np.arange(n) % 20), 1.0 + 2.0 * (np.arange(n) // 20)]
    path = tmp_path / "pile.rrd"
    with Recorder(path) as rec:
        rec.log_scene([outline], np.zeros(n, dtype=int), box=(108.0, 402.0))
        rec.log_frame(0.0, gas, np.zeros(n), {"kinetic_energy": 5.0, "contacts": 0}, step=0)
        rec.log_frame(4.0, pile, np.zeros(n), {"kinetic_energy": 0.0, "contacts": 80}, step=100, force=True)
        rec.log_rve((50.0, 3.0), 5.0)
        if with_summary:
            rec.log_summary({"phi": 0.8123, "Z": 3.9, "n_grains": n, "extra": [1, 2]})
    lo = pile.min(axis=0) - 1.6
    hi = pile.max(axis=0) + 1.6
    return path, lo, hi


def test_packing_view_frames_the_final_pile_not_the_box(tmp_path) -> None:
    path, lo, hi = settled_pile(tmp_path)
    (view,) = [v for v in read_blueprint(path)["views"] if v["class"] == "3D"]
    assert view["origin"] == "/packing"
    eye = view["properties"]["EyeControls3D:position"]
    target = view["properties"]["EyeControls3D:look_target"]
    assert eye[:2] == pytest.approx(target[:2]) and eye[2] > 0  # straight down on the plane
    assert view["properties"]["EyeControls3D:eye_up"] == [0.0, 1.0, 0.0]  # world y up on screen
    seen_lo, seen_hi = camera_view_rect(eye, VIEW_ASPECT)  # the default layout's view; wider shows more
    assert np.all(seen_lo <= lo) and np.all(seen_hi >= hi)  # the whole pile is in view
    assert seen_hi[1] - seen_lo[1] < 0.2 * 402.0  # ... and fills it: far less than the box height
    # A wide pile (62 x 6 m here) is framed by its width in the view's shape, not as if it were square.
    assert seen_hi[0] - seen_lo[0] < 1.15 * (hi - lo)[0]
    assert camera_view_rect(eye)[1][0] - camera_view_rect(eye)[0][0] < seen_hi[0] - seen_lo[0]


def test_blueprint_has_summary_and_whole_pour_metrics_on_sim_time(tmp_path) -> None:
    path, _, _ = settled_pile(tmp_path)
    bp = read_blueprint(path)
    assert bp["time_panel"]["TimePanelBlueprint:timeline"] == "sim_time"
    docs = [v for v in bp["views"] if v["class"] == "TextDocument"]
    assert [v["origin"] for v in docs] == ["/summary"]
    plots = {v["origin"]: v for v in bp["views"] if v["class"] == "TimeSeries"}
    assert set(plots) == {"/metrics/kinetic_energy", "/metrics/contacts"}
    assert plots["/metrics/kinetic_energy"]["name"] == "kinetic energy (J/m)"
    (ranges,) = [v for k, v in plots["/metrics/contacts"]["properties"].items() if "VisibleTimeRanges" in k]
    assert ranges["timeline"] == "sim_time"
    # An infinite boundary is the union's null variant; a cursor-relative one would carry a number.
    assert ranges["range"] == {"start": None, "end": None}
    (_, text), = read_component(path, "summary", "TextDocument:text")
    assert "| phi | 0.8123 |" in text[0] and '"extra"' in text[0]
    (_, names), = read_component(path, "metrics/contacts", "SeriesLines:names")
    assert names == ["contacts (grain pairs)"]


def test_blueprint_without_summary_or_frames(tmp_path) -> None:
    path, _, _ = settled_pile(tmp_path, with_summary=False)
    assert not [v for v in read_blueprint(path)["views"] if v["class"] == "TextDocument"]
    empty = tmp_path / "empty.rrd"
    with Recorder(empty) as rec:
        rec.log_scene([c_shape()], np.zeros(3, dtype=int), box=(36.0, 402.0))
    (view,) = [v for v in read_blueprint(empty)["views"] if v["class"] == "3D"]
    seen_lo, seen_hi = camera_view_rect(view["properties"]["EyeControls3D:position"])
    assert seen_hi[1] - seen_lo[1] >= 402.0  # nothing poured yet: the box is what there is


def test_metrics_go_out_in_columns_not_a_chunk_per_scalar(tmp_path, monkeypatch) -> None:
    import rerun as rr

    import warpgrain.record as record

    monkeypatch.setattr(record, "METRIC_FLUSH_ROWS", 4)
    path = tmp_path / "m.rrd"
    with Recorder(path) as rec:
        rec.log_scene([c_shape()], np.zeros(2, dtype=int))
        for k in range(10):
            rec.log_frame(0.5 * k, np.zeros((2, 2)), np.zeros(2), {"kinetic_energy": 10.0 - k}, step=k)
    chunks = [
        c.num_rows
        for c in rr.chunk.RrdReader(str(path)).store().stream()
        if str(c.entity_path) == "/metrics/kinetic_energy" and not c.is_static
    ]
    assert sorted(chunks) == [2, 4, 4]  # two full batches, the rest on close
    t, v = read_metric(path, "kinetic_energy")
    assert t.tolist() == [0.5 * k for k in range(10)] and v.tolist() == [10.0 - k for k in range(10)]
    steps = read_component(path, "metrics/kinetic_energy", "Scalars:scalars", "step")
    assert [s for s, _ in steps] == list(range(10))


def test_small_packing_frames_cost_no_more_than_their_poses(tmp_path, monkeypatch) -> None:
    """40 grains (an optimiser packing): 1,120 bytes of poses a frame. Rerun's default batcher,
    made to write every row at once as it did when a pour took longer per frame than its tick,
    cost ~4.8 KB a frame (a chunk per pose frame and per scalar); the recorder's own batcher
    merges by size, so the variable is ignored and a frame costs its (compressed) poses."""
    monkeypatch.setenv("RERUN_FLUSH_NUM_ROWS", "1")
    n, n_frames = 40, 60
    rng = np.random.default_rng(2)
    sizes = []
    for frames in (0, n_frames):
        path = tmp_path / f"small{frames}.rrd"
        with Recorder(path) as rec:
            rec.log_scene([c_shape()], np.zeros(n, dtype=int), box=(20.0, 100.0))
            for f in range(frames):
                metrics = {"kinetic_energy": float(f), "contacts": f}
                rec.log_frame(0.2 * f, rng.uniform(0, 20, (n, 2)), rng.uniform(-3, 3, n), metrics, step=f)
        sizes.append(path.stat().st_size)
    per_frame = (sizes[1] - sizes[0]) / n_frames
    assert per_frame < 28 * n + 100


def square(side: float = 2.0) -> np.ndarray:
    h = 0.5 * side
    return np.array([[-h, -h], [h, -h], [h, h], [-h, h]])


def test_physics_layers_show_contacts_coordination_and_rattlers(tmp_path) -> None:
    # A row of four 2 m squares: 0-1 overlap by 0.2 m (0.4 m^2), 1-2 by 0.05 m (0.1 m^2), 2-3
    # just touch (no overlap). Degrees 1, 2, 2, 1: grains 0 and 3 are rattlers.
    pos = np.array([[0.0, 0.0], [1.8, 0.0], [3.75, 0.0], [5.75, 0.0]])
    pairs = np.array([[0, 1], [1, 2], [2, 3]])
    path = tmp_path / "phys.rrd"
    with Recorder(path) as rec:
        rec.log_scene([square()], np.zeros(4, dtype=int))
        rec.log_frame(0.0, pos, np.zeros(4), pairs=pairs)
    (_, ids), = read_component(path, "packing/coordination", "Points3D:class_ids", "sim_time")[-1:]
    assert ids == [1, 2, 2, 1]
    static_labels = read_component(path, "packing/coordination", "Points3D:labels")
    assert static_labels[0][1][2] == "grain 2, type 0"
    (_, rattlers), = read_component(path, "packing/rattlers", "Points3D:positions", "sim_time")
    assert np.allclose(np.array(rattlers)[:, :2], pos[[0, 3]])
    (_, strips), = read_component(path, "packing/contacts", "LineStrips3D:strips", "sim_time")
    assert np.allclose(np.array(strips)[:, :, :2], pos[pairs], atol=1e-2)  # centre to centre
    (_, widths), = read_component(path, "packing/contacts", "LineStrips3D:radii", "sim_time")
    assert widths[0] > widths[1] > widths[2]  # wider where the outlines overlap more
    assert widths[1] / widths[2] > 2.0


def test_physics_layers_switch_off(tmp_path) -> None:
    path = tmp_path / "plain.rrd"
    with Recorder(path, physics_layers=False) as rec:
        rec.log_scene([square()], np.zeros(2, dtype=int))
        rec.log_frame(0.0, np.array([[0.0, 0.0], [1.9, 0.0]]), np.zeros(2), pairs=np.array([[0, 1]]))
    ents = read_recording(path)["entities"]
    assert "/packing/grains/type_0" in ents
    assert not {"/packing/contacts", "/packing/coordination", "/packing/rattlers"} & set(ents)


def test_pluviate_no_layers_leaves_the_physics_layers_out(monkeypatch, capsys, tmp_path) -> None:
    """The command-line switch of the heavy layers: the same tiny pour with and without them."""
    from cli_helpers import run_cli

    from warpgrain.record import read_recording

    shape = Path(__file__).resolve().parents[1] / "data" / "examples" / "disk.csv"
    entities = {}
    for flag in ("--layers", "--no-layers"):
        out = tmp_path / flag.strip("-")
        code, _, err = run_cli(monkeypatch, capsys, "pluviate", "--shape", str(shape), "--n", "8", "--preset",
                               "fast", "--t-max", "0.5", "--no-progress", flag, "--out", str(out))
        assert code == 0, err
        entities[flag] = set(read_recording(out / "packing.rrd")["entities"])
    layers = {"/packing/contacts", "/packing/coordination", "/packing/rattlers"}
    assert layers <= entities["--layers"]
    assert not layers & entities["--no-layers"]
    assert "/packing/grains/type_0" in entities["--no-layers"] and "/summary" in entities["--no-layers"]
