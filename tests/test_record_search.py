"""The search recording read back with rerun's reader: orientation, axes and the default layout."""

from __future__ import annotations

import numpy as np
import pytest

from optimize.recording import SearchRecorder, axis_ticks, surrogate_grid
from warpgrain.record import read_blueprint, read_component

# Not square, not centred: a flip of either axis or a swap of z3 and z4 moves the maximum.
BOUNDS = np.array([[-4.0, 4.0], [-4.0, 2.0]])
RES = 21
PEAK = (15, 3)  # grid node (i, j): z3 = z3_15 (right of centre), z4 = z4_3 (near the bottom)


def synthetic_search(path: str) -> tuple[np.ndarray, list[float]]:
    """A recording of one surrogate with a single known maximum and the best point on it."""
    grid = surrogate_grid(BOUNDS, RES)
    peak = grid[PEAK[1] * RES + PEAK[0]]
    # Narrow enough that the neighbouring pixels get a visibly different colour (no ties in uint8).
    mean = np.exp(-np.sum((grid - peak) ** 2, axis=1) / 0.05).reshape(RES, RES)
    rec = SearchRecorder(path, BOUNDS, "phi", image_res=RES)
    other = [-3.0, 1.5]
    rec.log_evaluation(0, {"z": other, "valid": True, "value": 0.70}, {"z": other, "value": 0.70})
    best = {"z": peak.tolist(), "valid": True, "value": 0.85}
    rec.log_evaluation(1, best, best)
    rec.log_surrogate(2, mean)
    rec.close()
    return peak, other


def test_surrogate_maximum_and_best_point_land_on_the_same_pixel(tmp_path) -> None:
    path = str(tmp_path / "search.rrd")
    synthetic_search(path)
    (_, fmt), = read_component(path, "search/surrogate/mean", "Image:format", "evaluation")
    (_, buf), = read_component(path, "search/surrogate/mean", "Image:buffer", "evaluation")
    h, w = fmt[0]["height"], fmt[0]["width"]
    img = np.asarray(buf[0], dtype=np.uint8).reshape(h, w, 3).astype(float)
    # viridis is monotonic in brightness: its top (yellow, 253 231 37) has the largest R + G.
    row, col = np.unravel_index(np.argmax(img[..., 0] + img[..., 1]), (h, w))
    # The peak is near z4's lower bound, so on screen (z4 up) it is near the image's bottom row.
    assert row == RES - 1 - PEAK[1] and col == PEAK[0]
    best = read_component(path, "search/best", "Points2D:positions", "evaluation")
    x, y = best[-1][1][0]
    assert (int(np.floor(x)), int(np.floor(y))) == (col, row)


def test_points_keep_z4_up_and_z3_right(tmp_path) -> None:
    path = str(tmp_path / "search.rrd")
    peak, other = synthetic_search(path)
    (_, pts), = read_component(path, "search/points", "Points2D:positions", "evaluation")[-1:]
    (x0, y0), (x1, y1) = pts  # `other` (z3 -3, z4 1.5) then the peak (z3 2.0, z4 -2.8)
    assert x0 < x1 and y0 < y1  # smaller z3: further left; larger z4: higher (smaller y, y is down)


def test_axes_are_labelled_in_s_units(tmp_path) -> None:
    path = str(tmp_path / "search.rrd")
    synthetic_search(path)
    (_, labels), = read_component(path, "search/axes", "Points2D:labels")
    (_, anchors), = read_component(path, "search/axes", "Points2D:positions")
    where = dict(zip(labels, map(tuple, anchors), strict=True))
    assert any(label.startswith("z3") for label in labels) and any(label.startswith("z4") for label in labels)
    n3 = len(axis_ticks(*BOUNDS[0]))
    z4_ticks = labels[n3 : n3 + len(axis_ticks(*BOUNDS[1]))]
    assert z4_ticks[0] == "-4" and z4_ticks[-1] == "2"
    y_of = [anchors[n3 + k][1] for k in range(len(z4_ticks))]
    assert np.all(np.diff(y_of) < 0)  # z4's ticks climb the screen
    assert where["-4"][0] < where["4"][0]  # z3's ticks run left to right (the first "-4" is z3's)


def test_blueprint_frames_the_search_on_the_evaluation_timeline(tmp_path) -> None:
    path = str(tmp_path / "search.rrd")
    synthetic_search(path)
    bp = read_blueprint(path)
    (view,) = [v for v in bp["views"] if v["class"] == "2D" and v["origin"] == "/search"]
    bounds = view["properties"]["VisualBounds2D:range"]
    assert bounds["x_range"][0] < 0 < RES < bounds["x_range"][1]
    assert bounds["y_range"][0] < 0 < RES < bounds["y_range"][1]
    assert (bounds["x_range"][1] - bounds["x_range"][0]) < 2 * RES  # framed on S, not far beyond
    assert bp["time_panel"]["TimePanelBlueprint:timeline"] == "evaluation"


def test_axis_ticks_cover_the_bounds() -> None:
    assert axis_ticks(-4.0, 4.0).tolist() == [-4.0, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0, 4.0]
    assert axis_ticks(-1.0, 0.5).tolist() == pytest.approx([-1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5])


def test_points_carry_value_link_and_grain(tmp_path) -> None:
    run = tmp_path / "run"
    path = str(run / "search.rrd")
    rec = SearchRecorder(path, BOUNDS, "Z", image_res=RES)
    packing = str(run / "packings" / "abc.rrd")  # absolute, as the evaluator writes it
    ellipse = np.c_[2.0 * np.cos(np.linspace(0, 6.28, 30)), 1.0 * np.sin(np.linspace(0, 6.28, 30)) + 0.5]
    entry = {"z": [1.0, 1.0], "valid": True, "value": 3.912, "rrd": packing}
    rec.log_evaluation(0, entry, entry, vertices=ellipse)
    rec.log_evaluation(1, {"z": [-2.0, 0.0], "valid": False, "reason": "bottleneck"}, entry)
    rec.close()
    (_, labels), = read_component(path, "search/points", "Points2D:labels", "evaluation")[-1:]
    assert labels == ["#0 Z 3.912"]
    (_, links), = read_component(path, "search/points", "packing_recording", "evaluation")[-1:]
    assert links == ["packings/abc.rrd"]  # relative to the search recording's folder
    (_, text), = read_component(path, "evaluations", "TextDocument:text", "evaluation")[-1:]
    assert "[packings/abc.rrd](packings/abc.rrd)" in text[0] and "invalid: bottleneck" in text[0]
    (_, strips), = read_component(path, "search/grains", "LineStrips2D:strips", "evaluation")[-1:]
    outline = np.array(strips[0])
    centre = np.array(rec.to_pixels([1.0, 1.0]))
    assert np.allclose(outline.mean(axis=0), centre, atol=0.2)  # drawn at its point
    width, height = np.ptp(outline, axis=0)
    assert width > 1.5 * height  # the 2:1 ellipse keeps its shape, lying along z3


def test_best_and_latest_do_not_cover_the_points_labels(tmp_path) -> None:
    path = str(tmp_path / "search.rrd")
    rec = SearchRecorder(path, BOUNDS, "phi", image_res=RES)
    good = {"i": 0, "z": [1.0, 1.0], "valid": True, "value": 0.8}
    rec.log_evaluation(0, good, good)
    rec.log_evaluation(1, {"z": [-2.0, 0.0], "valid": False, "reason": "bottleneck"}, good)
    rec.log_evaluation(2, {"z": [2.0, -1.0], "valid": True, "value": 0.7}, good)
    rec.close()
    assert not read_component(path, "search/best", "Points2D:labels", "evaluation")  # the point says it
    latest = dict(read_component(path, "search/latest", "Points2D:labels", "evaluation"))
    assert latest[1] == ["#1"]  # an invalid point has no label of its own
    assert latest[2] == []  # ... and is cleared, not left on the next, valid, one


def test_uncertainty_view_is_dark_where_the_surrogate_is_sure(tmp_path) -> None:
    """The posterior std goes into its own view in the same pixel frame (z4 up): its darkest pixel
    is where the std is smallest, and the evaluated points are drawn over it."""
    path = str(tmp_path / "search.rrd")
    grid = surrogate_grid(BOUNDS, RES)
    sure = grid[PEAK[1] * RES + PEAK[0]]
    std = (0.01 + np.hypot(*(grid - sure).T)).reshape(RES, RES)
    rec = SearchRecorder(path, BOUNDS, "phi", image_res=RES)
    for k, z in enumerate(([-3.0, 1.5], sure.tolist())):
        entry = {"z": z, "valid": True, "value": 0.7 + 0.1 * k}
        rec.log_evaluation(k, entry, entry)
    rec.log_surrogate(2, np.zeros((RES, RES)), std)
    rec.close()
    (_, fmt), = read_component(path, "uncertainty/std", "Image:format", "evaluation")
    (_, buf), = read_component(path, "uncertainty/std", "Image:buffer", "evaluation")
    img = np.asarray(buf[0], dtype=np.uint8).reshape(fmt[0]["height"], fmt[0]["width"])
    row, col = np.unravel_index(np.argmin(img), img.shape)
    assert (row, col) == (RES - 1 - PEAK[1], PEAK[0]) and img.max() == 255
    (_, pts), = read_component(path, "uncertainty/points", "Points2D:positions", "evaluation")[-1:]
    assert len(pts) == 2
    views = {v["origin"]: v for v in read_blueprint(path)["views"]}
    assert "/uncertainty" in views and views["/uncertainty"]["class"] == "2D"


def test_gp_std_is_smallest_at_the_evaluated_points() -> None:
    """The law the uncertainty view shows: a GP fitted to points in one quadrant of S is surer at
    them than in the opposite corner, far from every point."""
    from optimize.surrogate import fit_surrogate, posterior_mean_std

    rng = np.random.default_rng(3)
    x = rng.uniform(0.5, 3.5, (8, 2))
    bounds = np.array([[-4.0, 4.0], [-4.0, 4.0]])
    model = fit_surrogate(x, np.sin(x[:, 0]) + 0.1 * x[:, 1], bounds, seed=0)
    _, at = posterior_mean_std(model, x)
    _, away = posterior_mean_std(model, rng.uniform(-4.0, -3.0, (5, 2)))
    assert at.max() < 0.5 * away.min()
