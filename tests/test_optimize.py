"""The optimiser's search loop, on cheap stand-in objectives (no simulation).

The real decode -> pluviate -> measure evaluation is exercised in test_optimize_real.py.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from optimize.objective import (
    BUMP_ARGMAX,
    FunctionEvaluator,
    bump_coordination,
    bump_function,
    bump_phi,
    check_objective,
    objective_value,
)
from optimize.search import SearchConfig, run_search
from optimize.space import check_bounds, grid_points, parse_bounds
from warpgrain.errors import UserError

# Cheaper acquisition optimisation for tests that check bookkeeping rather than search quality.
FAST = {"num_restarts": 3, "raw_samples": 64, "mc_samples": 64}


def cfg(**kw: object) -> SearchConfig:
    return SearchConfig(**kw)  # type: ignore[arg-type]


# =============================================================================== search quality
def test_search_finds_the_known_optimum_of_a_test_function(tmp_path):
    # bump_phi = 0.70 + 0.18 * bump: global max 0.88 at (2.2, -1.3), a lower hill (0.79) at (-2.5, 2.5).
    assert bump_function(BUMP_ARGMAX) == pytest.approx(1.0, abs=1e-12)
    res = run_search(
        FunctionEvaluator(), cfg(objective="phi", budget=20, seed=0), str(tmp_path), record=False
    )
    assert res["evaluations"] == 20 and len(res["history"]) == 20
    # Tolerance: within 0.25 latent units of the argmax and 0.1% of the maximum, after 20 evaluations.
    assert np.hypot(*(np.array(res["best_z"]) - BUMP_ARGMAX)) < 0.25
    assert res["best_value"] >= 0.88 * 0.999
    assert res["best_value"] == pytest.approx(bump_phi(np.array(res["best_z"])), rel=1e-12)
    # The GP took over after the Sobol start and its own best guess is near the optimum too.
    sources = [e["source"] for e in res["history"]]
    assert sources[:5] == ["sobol"] * 5 and sources.count("gp") >= 10
    # result.json counts where the points came from, as the history says
    assert res["n_by_source"] == {src: sources.count(src) for src in ("sobol", "gp", "repeat", "random")}
    assert sum(res["n_by_source"].values()) == res["evaluations"]
    assert res["n_by_source"]["sobol"] == res["n_init"]
    assert np.hypot(*(np.array(res["surrogate_best"]["z"]) - BUMP_ARGMAX)) < 0.3


def test_objective_z_and_mix_pick_their_own_maxima():
    z_phi, z_z = BUMP_ARGMAX, -BUMP_ARGMAX  # bump_coordination peaks at -BUMP_ARGMAX
    m_phi = {"phi": bump_phi(z_phi), "Z": bump_coordination(z_phi)}
    m_z = {"phi": bump_phi(z_z), "Z": bump_coordination(z_z)}
    assert objective_value(m_phi, "phi") > objective_value(m_z, "phi")
    assert objective_value(m_z, "Z") > objective_value(m_phi, "Z")
    # mix = w phi / 0.9069 + (1 - w) Z / 4
    assert objective_value({"phi": 0.9069, "Z": 4.0}, "mix", 0.3) == pytest.approx(1.0, abs=1e-4)
    assert objective_value({"phi": 0.8, "Z": 3.0}, "mix", 1.0) == pytest.approx(0.8 / 0.906899682, rel=1e-6)
    assert objective_value({"valid": False, "phi": 0.8, "Z": 3.0}, "phi") is None
    assert objective_value({"phi": float("nan"), "Z": 3.0}, "phi") is None


# =============================================================================== determinism, batches
def test_same_seed_gives_the_same_proposals_and_another_seed_others(tmp_path):
    runs = [
        run_search(FunctionEvaluator(), cfg(budget=b, seed=s, **FAST), str(tmp_path / f"r{k}"), record=False)
        for k, (s, b) in enumerate(((3, 8), (3, 8), (4, 5)))
    ]
    zs = [[e["z"] for e in r["history"]] for r in runs]
    assert zs[0] == zs[1]  # bit-identical, GP steps included
    assert zs[0][:5] != zs[2]
    assert [e["source"] for e in runs[0]["history"]].count("gp") == 3


def test_batches_of_q_points_respect_the_budget_and_are_distinct(tmp_path):
    res = run_search(
        FunctionEvaluator(), cfg(budget=10, batch=3, seed=1, **FAST), str(tmp_path), record=False
    )
    z = np.array([e["z"] for e in res["history"]])
    assert len(z) == 10  # 6 Sobol points (5 rounded up to whole batches), then q = 3, then the 1 left
    assert [e["source"] for e in res["history"]][:6] == ["sobol"] * 6
    d = np.hypot(*(z[:, None, :] - z[None, :, :]).transpose(2, 0, 1))
    assert d[~np.eye(10, dtype=bool)].min() > 1e-3 * np.hypot(8, 8)
    state = json.loads((tmp_path / "search_state.json").read_text())
    assert [p["z"] for p in state["proposals"]] == z.tolist()


def test_parallel_workers_give_the_same_search_as_one_worker(tmp_path):
    # Two spawned worker processes (the evaluator must pickle); the proposals do not depend on
    # which evaluation finishes first.
    a = run_search(
        FunctionEvaluator(), cfg(budget=6, batch=2, seed=2, **FAST), str(tmp_path / "a"), record=False
    )
    b = run_search(
        FunctionEvaluator(),
        cfg(budget=6, batch=2, seed=2, **FAST),
        str(tmp_path / "b"),
        workers=2,
        record=False,
    )
    assert [e["z"] for e in a["history"]] == [e["z"] for e in b["history"]]
    assert [e["value"] for e in a["history"]] == [e["value"] for e in b["history"]]


# =============================================================================== invalid decodes
def broken_left(z: np.ndarray) -> str | None:
    return "pieces: decoded image has 2 pieces" if z[0] < -1.0 else None


def test_invalid_decodes_are_recorded_kept_out_of_the_gp_and_do_not_stop_the_search(tmp_path, monkeypatch):
    import optimize.search as search

    seen_X: list[np.ndarray] = []
    real_fit = search.fit_surrogate

    def spy(X, Y, bounds, seed=0):
        seen_X.append(np.array(X))
        return real_fit(X, Y, bounds, seed=seed)

    monkeypatch.setattr(search, "fit_surrogate", spy)
    ev = FunctionEvaluator(name="bump-broken-left", invalid=broken_left)
    res = run_search(ev, cfg(budget=10, seed=0, **FAST), str(tmp_path), record=False)
    bad = [e for e in res["history"] if not e["valid"]]
    assert bad and res["n_invalid"] == len(bad)
    for e in bad:
        assert e["z"][0] < -1.0 and e["value"] is None and e["stage"] == "decode"
        assert e["reason"].startswith("pieces")
    assert seen_X and all((X[:, 0] >= -1.0).all() for X in seen_X)  # no invalid point in the GP's data
    assert res["best_value"] is not None and res["best_z"][0] >= -1.0
    # The invalid points are stored too: a rerun does not decode them again.
    again = run_search(ev, cfg(budget=10, seed=0, **FAST), str(tmp_path), record=False)
    assert again["n_simulated"] == 0 and again["n_cached"] == 10


def test_an_evaluation_that_crashes_is_reported_not_stored_and_the_search_goes_on(tmp_path):
    res = run_search(
        FunctionEvaluator(name="flaky", phi_fn=flaky_phi),
        cfg(budget=7, seed=5, **FAST),
        str(tmp_path),
        record=False,
    )
    bad = [e for e in res["history"] if not e["valid"]]
    assert len(bad) >= 1 and all(e["stage"] == "evaluation" and "RuntimeError" in e["reason"] for e in bad)
    assert res["best_value"] is not None
    # Crashed evaluations are not in the store (a rerun retries them); the others are.
    from optimize.store import open_store

    with open_store(tmp_path / "store.sqlite", readonly=True) as st:
        assert len(st) == 7 - len(bad)
        assert len(st.failures()) == len(bad)


def flaky_phi(z: np.ndarray) -> float:
    if z[1] > 2.0:
        raise RuntimeError("simulation blew up")
    return bump_phi(z)


# =============================================================================== kill and resume
def killing_phi(z: np.ndarray) -> float:
    # Dies (like a SIGINT) on the call that finds the marker file; counts calls in a file.
    calls = os.environ["OPT_TEST_CALLS"]
    with open(calls, "a") as f:
        f.write("x\n")
    with open(calls) as f:
        n = sum(1 for _ in f)
    if n == int(os.environ.get("OPT_TEST_KILL_AT", "0")):
        raise KeyboardInterrupt
    return bump_phi(z)


def test_kill_and_resume_reruns_no_finished_evaluation(tmp_path, monkeypatch):
    calls = tmp_path / "calls.txt"
    monkeypatch.setenv("OPT_TEST_CALLS", str(calls))
    ev = FunctionEvaluator(name="bump-counted", phi_fn=killing_phi)
    c = cfg(budget=9, batch=2, seed=7, **FAST)
    out = str(tmp_path / "run")

    monkeypatch.setenv("OPT_TEST_KILL_AT", "7")  # dies inside the 4th batch (evaluations 6 and 7)
    with pytest.raises(KeyboardInterrupt):
        run_search(ev, c, out)
    assert calls.read_text().count("x") == 7
    assert not os.path.exists(os.path.join(out, "search.rrd"))  # no half-written recording
    assert not any(".tmp" in f for f in os.listdir(out))

    monkeypatch.setenv("OPT_TEST_KILL_AT", "0")
    res = run_search(ev, c, out)
    # 6 finished before the kill; the 7th died, so 9 - 6 = 3 evaluations are run now.
    assert res["n_simulated"] == 3 and res["n_cached"] == 6 and res["n_replayed"] == 8
    assert calls.read_text().count("x") == 7 + 3

    # The resumed search is the uninterrupted one, point for point.
    ref = run_search(
        FunctionEvaluator(name="bump-counted", phi_fn=killing_phi), c, str(tmp_path / "ref"), record=False
    )
    assert [e["z"] for e in res["history"]] == [e["z"] for e in ref["history"]]
    assert [e["cached"] for e in res["history"]] == [True] * 6 + [False] * 3
    assert os.path.getsize(res["paths"]["recording"]) > 0

    # A larger budget extends the finished run: only the new points are evaluated.
    before = calls.read_text().count("x")
    more = run_search(ev, cfg(budget=11, batch=2, seed=7, **FAST), out, record=False)
    assert more["n_simulated"] == 2 and more["n_cached"] == 9
    assert [e["z"] for e in more["history"]][:9] == [e["z"] for e in res["history"]]
    assert calls.read_text().count("x") == before + 2


# =============================================================================== files
def test_result_json_and_the_search_recording(tmp_path):
    from warpgrain.record import read_recording

    stale = tmp_path / "search.rrd.tmp999999999"  # left by a run killed with SIGKILL (no such PID now)
    stale.write_bytes(b"partial")
    res = run_search(FunctionEvaluator(), cfg(budget=7, seed=0, image_res=16, **FAST), str(tmp_path))
    assert not stale.exists()
    on_disk = json.loads((tmp_path / "result.json").read_text())
    for k in ("best_z", "best_value", "history", "evaluations"):
        assert k in on_disk
    assert on_disk["evaluations"] == 7 and on_disk["finished"] is True
    # the best is the evaluated point of largest posterior mean; its value, the mean of its pours
    assert on_disk["best"]["selected_by"] == "posterior mean"
    at_best = [e["value"] for e in on_disk["history"] if e["z"] == on_disk["best_z"]]
    assert on_disk["best_value"] == pytest.approx(np.mean(at_best), rel=1e-12)
    assert on_disk["best_observed"]["value"] == max(e["value"] for e in on_disk["history"])
    assert len(on_disk["best_z_L"]) == 20 and on_disk["best_z_L"][1] == -4.0
    assert on_disk["best_z_L"][2:4] == on_disk["best_z"] and res["best_z"] == on_disk["best_z"]
    rec = read_recording(res["paths"]["recording"])
    ents = rec["entities"]
    assert ents["/objective/value"]["rows"] == 7 and ents["/search/points"]["rows"] == 7
    # One surrogate image per GP step (evaluations 5 and 6) plus the final one.
    assert ents["/search/surrogate/mean"]["rows"] == 3
    assert "evaluation" in rec["timelines"]


# =============================================================================== grid mode
def test_grid_mode_evaluates_the_papers_121_points_and_draws_the_maps(tmp_path):
    from optimize.grid import grid_maps, run_grid

    res = run_grid(FunctionEvaluator(), str(tmp_path), objective="Z", record=False)
    assert res["evaluations"] == 121 and res["mode"] == "grid"
    z3, z4, maps = grid_maps(res)
    assert np.allclose(z3, np.arange(-4, 4.01, 0.8)) and np.allclose(z4, z3)
    assert maps["phi"].shape == (11, 11)
    j, i = 4, 9  # [j, i] is at (z3[i], z4[j])
    assert maps["phi"][j, i] == pytest.approx(bump_phi(np.array([z3[i], z4[j]])))
    # The best of the grid is the grid point nearest Z's peak at (-2.2, 1.3): (-2.4, 1.6).
    assert res["best_z"] == pytest.approx([-2.4, 1.6])
    assert res["best_value"] == pytest.approx(np.nanmax(maps["Z"]))
    png = tmp_path / "fig7_latent_maps.png"
    assert png.stat().st_size > 10_000 and res["paths"]["figure"] == str(png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_grid_points_are_the_papers_grid_in_row_major_order():
    """The law, written out: 11 x 11 points of step 0.8 on [-4, 4]^2, row j * 11 + i at
    (-4 + 0.8 i, -4 + 0.8 j), each exact to 1e-12 (store keys hash them); sub-box bounds keep it."""
    z3, z4, pts = grid_points()
    expected = np.array([(-4.0 + 0.8 * i, -4.0 + 0.8 * j) for j in range(11) for i in range(11)])
    assert pts.shape == (121, 2) and np.abs(pts - expected).max() < 1e-12
    assert np.array_equal(z3, pts[:11, 0]) and np.array_equal(z4, pts[::11, 1])
    _, _, sub = grid_points(np.array([[0.0, 1.0], [-2.0, 2.0]]), size=3)
    assert sub.tolist() == [[0.0, -2.0], [0.5, -2.0], [1.0, -2.0], [0.0, 0.0], [0.5, 0.0], [1.0, 0.0],
                            [0.0, 2.0], [0.5, 2.0], [1.0, 2.0]]


# =============================================================================== bad input
@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("-5,4,-4,4", "leave S's box"),
        ("-4,4.5", "leave S's box"),
        ("nan,4,-4,4", "finite"),
        ("1,-1,-4,4", "below its upper"),
        ("-4,4,-4", "2 or 4"),
        ("a,b", "numbers"),
    ],
)
def test_bad_bounds_are_user_errors(text, match):
    with pytest.raises(UserError, match=match):
        parse_bounds(text)


def test_bad_objective_weight_and_budget_are_user_errors(tmp_path):
    with pytest.raises(UserError, match="unknown objective 'volume'"):
        check_objective("volume")
    with pytest.raises(UserError, match="weight"):
        check_objective("mix", float("nan"))
    with pytest.raises(UserError, match="budget"):
        run_search(FunctionEvaluator(), cfg(budget=0), str(tmp_path))
    with pytest.raises(UserError, match="bounds"):
        check_bounds(np.array([[-4.0, 4.0], [-4.0, np.inf]]))
    assert parse_bounds("-4,4").tolist() == [[-4, 4], [-4, 4]]


# =============================================================================== noise (issue 16)
NOISE = 0.01
"""Pour-to-pour std of the noisy stand-in (phi units; a 150-grain pour scatters by about 0.02)."""


def sleepy_phi(z: np.ndarray) -> float:
    # A random sleep (the OS's entropy, not a seed): the order in which two workers finish varies.
    import random
    import time

    time.sleep(random.SystemRandom().uniform(0.0, 0.25))
    return bump_phi(z)


def test_proposals_and_best_do_not_depend_on_worker_timing(tmp_path):
    # Two spawned workers whose evaluations finish in random order, against one worker in order:
    # the same proposals (repeats and their seeds included), values, best and re-measurement.
    ev = FunctionEvaluator(name="bump-sleepy", phi_fn=sleepy_phi, noise_std=NOISE)
    c = dict(budget=10, batch=2, seed=3, incumbent_pours=2, remeasure=2, **FAST)
    a = run_search(ev, cfg(**c), str(tmp_path / "serial"), record=False)
    b = run_search(ev, cfg(**c), str(tmp_path / "two"), workers=2, record=False)

    def trace(r):
        return [(e["z"], e["value"], e["seed"], e["source"]) for e in r["history"]]

    assert trace(a) == trace(b)
    assert "repeat" in [e["source"] for e in a["history"]]  # the noisy path was taken
    assert (a["best_z"], a["best_value"]) == (b["best_z"], b["best_value"])
    assert [r["values"] for r in a["remeasured"]] == [r["values"] for r in b["remeasured"]]


def test_the_best_is_re_measured_with_fresh_seeds_and_reported_with_its_error_bar(tmp_path):
    from scipy.stats import t as student_t

    from optimize.search import pour_seed

    ev = FunctionEvaluator(name="bump-noisy", noise_std=NOISE)
    c = cfg(budget=9, seed=2, incumbent_pours=2, remeasure=4, remeasure_points=2, **FAST)
    res = run_search(ev, c, str(tmp_path), record=False)
    best, rm = res["best"], res["remeasured"]
    # the best is the point of largest posterior mean (not the luckiest pour), re-measured first
    assert best["selected_by"] == "posterior mean" and rm[0]["z"] == best["z"] == res["best_z"]
    assert rm[0]["posterior_mean"] >= rm[1]["posterior_mean"] and rm[0]["z"] != rm[1]["z"]
    # fresh seeds: none of them poured anything during the search; the same four for both points
    search_seeds = {e["seed"] for e in res["history"]}
    assert rm[0]["seeds"] == rm[1]["seeds"] == res["seeds"]["remeasure"]
    assert len(set(rm[0]["seeds"])) == 4 and not set(rm[0]["seeds"]) & search_seeds
    assert res["seeds"]["remeasure"] == [pour_seed(2, "remeasure", j) for j in range(4)]
    # each value is that seed's pour of that point
    for r in rm:
        expect = [FunctionEvaluator(name="bump-noisy", noise_std=NOISE, seed=s)(np.array(r["z"]))["phi"]
                  for s in r["seeds"]]
        assert r["values"] == expect
    # mean, std (ddof 1), n and the 95 % t-interval of the mean; best_value is the re-measured mean
    v = np.array(rm[0]["values"])
    half = student_t.ppf(0.975, 3) * v.std(ddof=1) / 2.0
    assert rm[0]["n"] == 4 and rm[0]["mean"] == pytest.approx(v.mean(), rel=1e-12)
    assert rm[0]["std"] == pytest.approx(v.std(ddof=1), rel=1e-12)
    assert rm[0]["ci95_half"] == pytest.approx(half, rel=1e-9)
    assert rm[0]["ci95"] == pytest.approx([v.mean() - half, v.mean() + half], rel=1e-12)
    assert res["best_value"] == best["value"] == rm[0]["mean"] and best["value_source"] == "remeasured"
    assert best["remeasured"]["ci95_half"] == rm[0]["ci95_half"]
    d = rm[1]["difference_to_best"]
    assert d["mean"] == pytest.approx(rm[0]["mean"] - rm[1]["mean"], rel=1e-12) and d["ci95_half"] > 0
    # the re-measured pours are stored: a rerun pours nothing
    again = run_search(ev, c, str(tmp_path), record=False)
    assert again["n_simulated"] == 0 and again["remeasured"] == rm


def test_a_noise_aware_fit_recovers_the_noise_of_a_noisy_stand_in():
    from optimize.space import S_BOUNDS
    from optimize.surrogate import fit_surrogate, noise_std

    ratios = []
    for k in range(5):
        rng = np.random.default_rng(k)
        X = rng.uniform(-4.0, 4.0, (24, 2))
        X = np.vstack([X, X[:6]])  # 6 points poured twice, as the search repeats its incumbents
        Y = np.array([bump_phi(x) for x in X]) + NOISE * rng.standard_normal(len(X))
        ratios.append(noise_std(fit_surrogate(X, Y, S_BOUNDS, seed=0)) / NOISE)
        if k == 0:  # a fixed noise level is used as given
            fixed = fit_surrogate(X, Y, S_BOUNDS, seed=0, noise_var=NOISE**2)
            assert noise_std(fixed) == pytest.approx(NOISE, rel=1e-6)
    # 30 pours estimate a std to about 15 %: each fit within a factor 1.6, their median within 25 %
    assert all(0.6 < r < 1.6 for r in ratios), ratios
    assert 0.75 < float(np.median(ratios)) < 1.25, ratios
    # a noise-free surface fits with (almost) no noise
    X = np.random.default_rng(9).uniform(-4.0, 4.0, (20, 2))
    clean = fit_surrogate(X, np.array([bump_phi(x) for x in X]), S_BOUNDS, seed=0)
    assert noise_std(clean) < 0.1 * NOISE


def test_remeasure_settings_are_user_errors(tmp_path):
    for field, value in (("remeasure", -1), ("remeasure_points", 0), ("incumbent_pours", 0)):
        with pytest.raises(UserError, match=f"--{field.replace('_', '-')} must be an integer"):
            run_search(FunctionEvaluator(), cfg(budget=3, **{field: value}), str(tmp_path))
