"""Peer comparison: the paper's 900-grain pluviation in pymunk (Chipmunk2D) and in warpgrain.

    python benchmarks/peer_pymunk.py [--shape convex|disk] [--n 900] [--preset fast]
        [--vertices 40] [--pymunk-dt 0.0016667] [--pymunk-damping 0.1] [--sleep] [--slop 0.01]
        [--t-max 60] [--seed 0] [--device cpu] [--engines both|pymunk|warpgrain] [--note TEXT]
        [--out benchmarks/results/peer_pymunk.json] [--md benchmarks/results/peer_pymunk.md]

Both engines start from the *same* gas state: `warpgrain.sim.scenes.pluviation` (the paper's
108 x 402 m open box, 900 grains on a 6 m grid, uniform random orientations and velocities up to
20 m/s, seed ``--seed``) is built once, and the pymunk bodies take their positions, angles,
velocities and spins from that warpgrain state. Both get the same polygon:

- ``convex`` (default): the library grain at (R, C, A) = (0.5, 1.0, 0.4), realisation 0, as
  pinned in ``benchmarks/scenes/convex.csv`` (area 6 m^2; see speed_vs_error.scene_grain),
  replaced by its convex hull decimated to
  ``--vertices`` hull vertices (a subset of hull vertices, so still convex; pymunk's Poly must be
  convex), rebuilt as a warpgrain `Grain` and scaled back to 6 m^2;
- ``disk``: a pymunk Circle of area 6 m^2 against ``disk_grain(1.0).scaled_to_area(6.0)``.

Material: density 2650 kg/m^3 (pymunk: ``shape.density``, so mass = density * area and the
moment come from the shape), mu 0.5, e_n 0.4, g 9.81 m/s^2. Chipmunk combines a pair's friction
and elasticity as the *product* of the two shapes' values (cpArbiterUpdate: ``e = a->e * b->e``),
so every shape (grains and walls) gets friction sqrt(0.5) and elasticity sqrt(0.4): each pair then
has mu 0.5 and restitution 0.4. Walls are static segments of radius 1 m whose inner faces are the
box's floor and sides.

pymunk settings (what a user would pick), each a flag:

- iterations: Chipmunk's default (10). Sleeping off by default (``--sleep`` turns it on; it did
  not make this pour cheaper).
- damping ``--pymunk-damping`` gamma = 0.1/s (space.damping = exp(-0.1) = 0.905). warpgrain's
  presets damp at 1/s, but only grains that touch something; Chipmunk's damping acts on every
  body, free flight included. gamma = 1/s on every body caps the fall at g / gamma = 9.8 m/s
  (grains poured from up to 360 m land at ~10 m/s instead of ~80 m/s, pack looser, phi 0.81 in
  our run) and is therefore *not* comparable; 0.1/s changes a 360 m fall by ~15 % and still
  damps the pile's ring-down. Chipmunk's impulse solver also settles without any damping.
- time step ``--pymunk-dt`` 1/600 s: Chipmunk has no continuous collision detection, and grains
  hit the pile at up to ~85 m/s; at 1/600 s they move 0.14 m per step, 8 % of the grain's width
  (1.75 m), and the pile comes to rest with overlaps <= the slop. 1/300 s (0.28 m per step) also
  came to rest; the sensitivity rows of the results show both.
- ``--slop`` 0.01 m: Chipmunk's default collision_slop (0.1) assumes pixel units and would allow
  3.6 % of a grain diameter of overlap; 0.01 m (0.4 %) is about warpgrain ``fast``'s static
  overlap at the bottom of the pile.

What is timed: the stepping loop only (warpgrain: `Solver.run` to rest, kernels compiled
beforehand on a throwaway copy, as benchmarks/bench_step.py does; pymunk: `Space.step` plus the
rest check every ``--check-every`` steps, about 1 % of its time). Both stop with the same rule:
the fastest boundary point of any grain (|v| + |omega| r_bound; a sleeping pymunk body counts as
0) below 0.01 m/s for 0.25 s, or ``--t-max`` seconds of simulated time. Both final packings are
measured by the same `warpgrain.measure.packing.measure_packing` call (50 m RVE, the box's walls),
as `run_pluviation` calls it. Z: each engine's own contacts (warpgrain: `Solver.contact_pairs`;
pymunk: grain pairs with an arbiter that has contact points); ``Z_gap``: the same rule for both,
exact polygons closer than ``--gap`` (0.01 m). Warpgrain's detection applied to the pymunk
packing (``Z_warpgrain_detection``) misses most of pymunk's contacts: they overlap by less than
its boundary nodes resolve, so it is reported, not used.

Output: one JSON object on stdout. ``--engines both`` stores the run under its shape in ``--out``
(``runs``; other shapes' entries are kept), ``--engines pymunk`` under ``pymunk_variants`` (keyed by
its settings), and ``--md`` is rewritten from everything stored; both files are written
atomically. ``code`` records which warpgrain was imported (run with ``PYTHONPATH=DIR`` to time a
snapshot). CPU time (``time.process_time``) is reported next to wall time because the box is
shared; Warp's CPU backend and Chipmunk (unthreaded) each use one core.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONVEX_POINT = (0.5, 1.0, 0.4)
"""(R, C, A) grid point of the convex elongated grain."""
GRAIN_AREA = 6.0
"""m^2, the paper's grain area."""
GOAL_RATIO = 3.0
"""Issue 6: warpgrain `fast` within this factor of pymunk's wall time."""
WALL_RADIUS = 1.0
"""m: thickness (radius) of pymunk's wall segments; their inner faces lie on the box walls."""


# ================================================================== shapes
def library_grain():
    """The library's convex elongated grain at grid point `CONVEX_POINT`, realisation 0, area
    6 m^2, as pinned for the benchmarks in ``benchmarks/scenes/convex.csv`` (see
    `speed_vs_error.scene_grain`: a library rebuild must not change a benchmark's scene)."""
    from warpgrain.shape.grain import Grain, read_polygon_csv

    grain = Grain.from_polygon(read_polygon_csv(str(ROOT / "benchmarks" / "scenes" / "convex.csv")))
    return grain.scaled_to_area(GRAIN_AREA)


def decimated_hull(vertices: np.ndarray, n_vertices: int) -> np.ndarray:
    """(k, 2) m: the convex hull of ``vertices`` (V, 2), counter-clockwise, decimated to
    k = min(``n_vertices``, hull size) of its own vertices by Visvalingam-Whyatt: repeatedly drop
    the vertex whose triangle with its two neighbours has the smallest area (the vertex whose removal
    changes the outline least). A subset of a convex polygon's vertices is convex."""
    from scipy.spatial import ConvexHull

    v = np.asarray(vertices, dtype=np.float64)
    hull = v[ConvexHull(v).vertices]  # counter-clockwise in 2D
    keep = list(range(len(hull)))
    while len(keep) > max(3, int(n_vertices)):
        p = hull[keep]
        a, b = np.roll(p, 1, axis=0) - p, np.roll(p, -1, axis=0) - p
        keep.pop(int(np.argmin(np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))))
    return hull[keep]


def peer_grain(shape: str, n_vertices: int = 40):
    """The warpgrain `Grain` both engines use: ``"convex"`` (decimated hull of the library grain)
    or ``"disk"`` (a 720-gon of area 6 m^2, a Circle in pymunk)."""
    from warpgrain.shape.grain import Grain
    from warpgrain.sim.scenes import disk_grain

    if shape == "disk":
        return disk_grain(1.0).scaled_to_area(GRAIN_AREA)
    base = library_grain()
    poly = decimated_hull(base.vertices, n_vertices)
    meta = {"source": f"convex hull of library grain {CONVEX_POINT} r0, {len(poly)} vertices"}
    return Grain.from_polygon(poly, meta=meta).scaled_to_area(GRAIN_AREA)


# ================================================================== the shared scene
@dataclass
class PeerScene:
    """The shared start: warpgrain's model and gas state, and pymunk's space built from it."""

    shape: str
    grain: Any  # warpgrain Grain
    model: Any  # warpgrain Model
    state: Any  # warpgrain State (gas state, untouched)
    space: Any  # pymunk.Space
    bodies: list  # pymunk.Body, in warpgrain grain order
    settings: dict


def build_space(
    shape: str,
    grain: Any,
    snap: dict[str, np.ndarray],
    box_width: float,
    material: Any,
    damping: float,
    sleep: bool,
    slop: float,
    wall_height: float,
) -> tuple[Any, list, dict]:
    """pymunk space with one body per grain at the warpgrain ``snap`` (`State.numpy()`), static wall
    segments, and Chipmunk's defaults otherwise. ``damping``: gamma, 1/s (space.damping =
    exp(-gamma), the fraction of velocity kept per second); ``sleep``: enable Chipmunk's sleeping
    (idle 0.25 s; idle speed = Chipmunk's own estimate from gravity and dt); ``slop``: m of overlap
    Chipmunk leaves uncorrected (its default 0.1 assumes pixel units). Returns (space, bodies,
    settings)."""
    import pymunk

    space = pymunk.Space()
    space.gravity = (0.0, -float(material.gravity))
    space.damping = math.exp(-float(damping))
    space.collision_slop = float(slop)
    if sleep:
        space.sleep_time_threshold = float(material.rest_time)
    # Chipmunk multiplies the two shapes' values: sqrt on every shape gives mu and e_n per pair.
    friction = math.sqrt(float(material.mu))
    elasticity = math.sqrt(float(material.e_n))
    r = WALL_RADIUS
    w = float(box_width)
    walls = [
        pymunk.Segment(space.static_body, (-r - w, -r), (2 * w + r, -r), r),  # floor y = 0
        pymunk.Segment(space.static_body, (-r, -r), (-r, wall_height), r),  # x = 0
        pymunk.Segment(space.static_body, (w + r, -r), (w + r, wall_height), r),  # x = width
    ]
    for s in walls:
        s.friction, s.elasticity = friction, elasticity
    space.add(*walls)
    bodies = []
    verts = [tuple(map(float, p)) for p in grain.vertices]
    radius = math.sqrt(grain.area / math.pi)
    start = zip(snap["positions"], snap["angles"], snap["velocities"], snap["omegas"], strict=True)
    for p, a, v, om in start:
        body = pymunk.Body()
        s = pymunk.Circle(body, radius) if shape == "disk" else pymunk.Poly(body, verts)
        s.density = float(material.density)  # mass = density * area, moment from the shape
        s.friction, s.elasticity = friction, elasticity
        body.position = (float(p[0]), float(p[1]))
        body.angle = float(a)
        body.velocity = (float(v[0]), float(v[1]))
        body.angular_velocity = float(om)
        space.add(body, s)
        bodies.append(body)
    settings = {
        "iterations": space.iterations,
        "damping_gamma_per_s": float(damping),
        "space_damping": space.damping,
        "sleep_time_threshold": space.sleep_time_threshold,
        "idle_speed_threshold": space.idle_speed_threshold,
        "collision_slop_m": space.collision_slop,
        "collision_bias": space.collision_bias,
        "collision_persistence": space.collision_persistence,
        "shape_friction": friction,
        "shape_elasticity": elasticity,
        "pair_mu": friction * friction,
        "pair_restitution": elasticity * elasticity,
        "pymunk_shape": "Circle" if shape == "disk" else f"Poly ({len(verts)} vertices)",
        "walls": f"3 static segments, radius {r} m, inner faces on the box walls, {wall_height:.0f} m tall",
    }
    return space, bodies, settings


def build_scene(
    shape: str = "convex",
    n: int = 900,
    seed: int = 0,
    preset: str = "fast",
    n_vertices: int = 40,
    box: Any = None,
    device: str = "cpu",
    damping: float = 0.1,
    sleep: bool = False,
    slop: float = 0.01,
    grain: Any = None,
) -> PeerScene:
    """The shared scene: warpgrain's `pluviation` gas state and a pymunk space that copies it."""
    from warpgrain.sim import Box, get_preset
    from warpgrain.sim.scenes import pluviation

    grain = peer_grain(shape, n_vertices) if grain is None else grain
    box = Box(108.0, 402.0) if box is None else box
    material = get_preset(preset)
    model, state = pluviation([grain], n, box=box, seed=seed, params=material, device=device)
    snap = state.numpy()
    top = float(snap["positions"][:, 1].max()) + 200.0  # tall enough for any upward throw
    space, bodies, settings = build_space(
        shape, grain, snap, box.width, material, damping, sleep, slop, max(float(box.height), top)
    )
    return PeerScene(shape, grain, model, state, space, bodies, settings)


def pymunk_snapshot(bodies: list) -> dict[str, np.ndarray]:
    """Positions (n, 2) m, angles (n,) rad, velocities (n, 2) m/s, omegas (n,) rad/s of pymunk
    ``bodies`` (float64); sleeping bodies report zero velocity (they do not move)."""
    pos = np.array([tuple(b.position) for b in bodies], dtype=np.float64)
    ang = np.array([b.angle for b in bodies], dtype=np.float64)
    vel = np.array([tuple(b.velocity) for b in bodies], dtype=np.float64)
    om = np.array([b.angular_velocity for b in bodies], dtype=np.float64)
    asleep = np.array([b.is_sleeping for b in bodies], dtype=bool)
    vel[asleep] = 0.0
    om[asleep] = 0.0
    return {"positions": pos, "angles": ang, "velocities": vel, "omegas": om}


def max_boundary_speed(bodies: list, r_bound: float) -> float:
    """m/s: the fastest boundary point over awake pymunk ``bodies`` (the rest check; a plain loop,
    cheaper than a full `pymunk_snapshot`). NaN when a body's velocity is not finite."""
    hypot, fabs = math.hypot, math.fabs
    top = 0.0
    for b in bodies:
        if not b.is_sleeping:
            vx, vy = b.velocity
            s = hypot(vx, vy) + fabs(b.angular_velocity) * r_bound
            if not s <= top:  # also catches NaN
                if s != s:
                    return math.nan
                top = s
    return top


def boundary_speed(snap: dict[str, np.ndarray], r_bound: float) -> np.ndarray:
    """(n,) m/s: the fastest boundary point of each grain, |v| + |omega| r_bound (the rest rule's)."""
    return np.hypot(*snap["velocities"].T) + np.abs(snap["omegas"]) * r_bound


# ================================================================== runs
def run_pymunk(scene: PeerScene, dt: float, t_max: float, check_every: int = 64) -> dict[str, Any]:
    """Step the pymunk space to rest (warpgrain's rule) or ``t_max`` s; timings exclude set-up."""
    p = scene.model.params
    r_bound = float(scene.grain.bounding_radius)
    max_steps = int(math.ceil(t_max / dt))
    rest_steps = int(math.ceil(p.rest_time / dt))
    quiet_since: int | None = None
    steps, at_rest = 0, False
    step = scene.space.step
    t0, c0 = time.perf_counter(), time.process_time()
    while steps < max_steps:
        k = min(check_every, max_steps - steps)
        for _ in range(k):
            step(dt)
        steps += k
        top = max_boundary_speed(scene.bodies, r_bound)
        if not math.isfinite(top):
            raise RuntimeError(f"pymunk blew up (non-finite velocity) at step {steps}")
        if top < p.rest_speed:
            quiet_since = steps - k if quiet_since is None else quiet_since
            if steps - quiet_since >= rest_steps:
                at_rest = True
                break
        else:
            quiet_since = None
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "steps": steps,
        "sim_time_s": steps * dt,
        "dt": dt,
        "steps_per_s": steps / wall,
        "at_rest": at_rest,
        "stop_reason": "rest" if at_rest else "t_max",
    }


def pymunk_contacts(scene: PeerScene) -> tuple[np.ndarray, float]:
    """Grain pairs (m, 2) int64 (i < j) that have a pymunk arbiter with contact points now, and the
    deepest penetration, m (Chipmunk's contact distance, negative when overlapping)."""
    index = {id(b): i for i, b in enumerate(scene.bodies)}
    pairs: set[tuple[int, int]] = set()
    deepest = [0.0]

    def visit(arb: Any) -> None:
        pts = arb.contact_point_set.points
        if not pts:
            return
        deepest[0] = max(deepest[0], max(-c.distance for c in pts))
        a, b = (index.get(id(x)) for x in arb.bodies)
        if a is not None and b is not None and a != b:
            pairs.add((min(a, b), max(a, b)))

    for body in scene.bodies:
        body.each_arbiter(visit)
    arr = np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2)
    return arr, deepest[0]


def run_warpgrain(scene: PeerScene, t_max: float) -> tuple[dict[str, Any], Any]:
    """`Solver.run` to rest on (a copy of) the shared gas state; compile excluded from the timing.
    Returns (result, final state)."""
    from warpgrain.sim import Solver

    state = scene.state.copy()
    solver = Solver(scene.model)
    # compile every kernel (and warm the caches) on a throwaway copy, as bench_step.py does
    Solver(scene.model, dt=solver.dt).run(state.copy(), max_steps=256, until_rest=False)
    t0, c0 = time.perf_counter(), time.process_time()
    rep = solver.run(state, t_max=float(t_max), until_rest=True)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "steps": int(rep.steps),
        "sim_time_s": float(rep.sim_time_s),
        "dt": float(solver.dt),
        "steps_per_s": rep.steps / wall,
        "at_rest": bool(rep.at_rest),
        "stop_reason": str(rep.stop_reason),
        "pair_rebuilds": int(rep.pair_rebuilds),
        "node_checks_per_s": float(rep.node_checks_per_s),
    }, state


def warpgrain_pairs(scene: PeerScene, positions: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(m, 2) int64: grain pairs whose shapes overlap by warpgrain's detection (`Solver.contact_pairs`,
    boundary nodes in the other grain's level set) at these poses (n, 2) m, (n,) rad."""
    from warpgrain.sim import Solver

    state = scene.model.state(positions, angles)
    return np.asarray(Solver(scene.model).contact_pairs(state), dtype=np.int64).reshape(-1, 2)


def gap_pairs(grain: Any, positions: np.ndarray, angles: np.ndarray, gap: float) -> np.ndarray:
    """(m, 2) int64: grain pairs whose polygons (exact, shapely) are closer than ``gap`` m or overlap.

    An engine-neutral contact rule: pymunk leaves resting contacts overlapping by up to its slop and
    warpgrain by a spring's static overlap, and each engine's own contact test sees its own kind."""
    import shapely
    from shapely.geometry import Polygon

    polys = [Polygon(grain.placed(p, a)) for p, a in zip(positions, angles, strict=True)]
    tree = shapely.STRtree(polys)
    i, j = tree.query(polys, predicate="dwithin", distance=float(gap))
    keep = i < j
    return np.stack([i[keep], j[keep]], axis=1).astype(np.int64)


def measure(
    scene: PeerScene,
    positions: np.ndarray,
    angles: np.ndarray,
    pairs: np.ndarray | None = None,
    rve_diameter: float = 50.0,
    gap: float = 0.01,
) -> dict:
    """phi, Z, ... of a packing of the scene's grains (any engine's) by `measure_packing` with the
    box's walls, as `run_pluviation` calls it. ``pairs`` (m, 2): the contacts for Z (default:
    warpgrain's detection at these poses). Adds ``Z_gap``: Z with `gap_pairs` (``gap`` m), the same
    rule for every engine; ``n_contact_pairs`` and ``n_gap_pairs`` count pairs over all grains."""
    from warpgrain.measure.packing import coordination, in_circle, measure_packing
    from warpgrain.measure.run import model_walls

    model = scene.model
    if pairs is None:
        pairs = warpgrain_pairs(scene, positions, angles)
    m = measure_packing(
        list(model.grain_types),
        positions,
        angles,
        pairs,
        np.asarray(model.type_of_grain, dtype=np.int64),
        rve_diameter=rve_diameter,
        walls=model_walls(model),
    )
    near = gap_pairs(scene.grain, positions, angles, gap)
    inside = in_circle(positions, np.asarray(m.rve_center), m.rve_diameter)
    return {**m.as_dict(), "n_contact_pairs": int(len(pairs)), "gap_m": gap, "n_gap_pairs": int(len(near)),
            "Z_gap": coordination(near, len(positions), inside)}


def machine() -> dict[str, Any]:
    """The box this ran on."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "arch": platform.machine(), "cores": os.cpu_count(), "os": platform.platform(),
            "python": sys.version.split()[0]}


def code_version() -> dict[str, Any]:
    """Which warpgrain was imported: its path, the repository's HEAD commit and, when the package
    is this checkout's, whether its files differ from HEAD."""
    import subprocess

    import warpgrain

    src = Path(warpgrain.__file__).resolve().parent
    out: dict[str, Any] = {"warpgrain_path": str(src)}
    try:
        git = ["git", "-C", str(ROOT)]
        out["repo_head"] = subprocess.run([*git, "rev-parse", "HEAD"], capture_output=True, text=True,
                                          check=True).stdout.strip()
        if src == ROOT / "warpgrain":
            dirty = subprocess.run([*git, "status", "--porcelain", "warpgrain"], capture_output=True,
                                   text=True, check=True).stdout.split("\n")
            out["warpgrain_modified"] = [d[3:] for d in dirty if d.strip()]
    except (OSError, subprocess.CalledProcessError):
        pass
    return out


def run_peer(args: argparse.Namespace) -> dict[str, Any]:
    """Build the shared scene, run the selected engines, measure both packings."""
    import pymunk
    import warp as wp

    from warpgrain.shape.descriptors import describe

    scene = build_scene(args.shape, args.n, args.seed, args.preset, args.vertices, device=args.device,
                        damping=args.pymunk_damping, sleep=args.sleep, slop=args.slop)
    g = scene.grain
    d = describe(g)
    source = "disk_grain(1.0).scaled_to_area(6)" if args.shape == "disk" else g.meta["source"]
    wanted = ("k_n", "k_s", "mu", "e_n", "e_s", "density", "global_damping", "dt_factor", "rest_speed",
              "rest_time")
    result: dict[str, Any] = {
        "benchmark": "peer_pymunk",
        "shape": args.shape,
        "command": "python " + " ".join(shlex.quote(a) for a in [sys.argv[0], *sys.argv[1:]]),
        "machine": machine(),
        "device": args.device,
        "code": {**code_version(), "note": args.note},
        "versions": {"pymunk": pymunk.version, "chipmunk": pymunk.chipmunk_version.split("-")[0],
                     "warp": wp.config.version},
        "n": args.n,
        "seed": args.seed,
        "box": [float(scene.model.box.width), float(scene.model.box.height)],
        "grain": {"vertices": len(g.vertices), "area": g.area, "bounding_radius": g.bounding_radius,
                  "R": d["R"], "C": d["C"], "A": d["A"], "nodes": len(g.nodes),
                  "source": source},
        "warpgrain_settings": {"preset": args.preset,
                               **{k: v for k, v in scene.model.params.as_dict().items() if k in wanted}},
        "pymunk_settings": {**scene.settings, "dt": args.pymunk_dt, "check_every": args.check_every},
        "t_max": args.t_max,
    }
    if args.engines in ("both", "pymunk"):
        result["load_average_pymunk"] = list(os.getloadavg())
        pm = run_pymunk(scene, args.pymunk_dt, args.t_max, args.check_every)
        snap = pymunk_snapshot(scene.bodies)
        arb_pairs, deepest = pymunk_contacts(scene)
        pm.update(measure(scene, snap["positions"], snap["angles"], pairs=arb_pairs, gap=args.gap))
        pm["Z_warpgrain_detection"] = measure(scene, snap["positions"], snap["angles"], gap=args.gap)["Z"]
        pm["max_overlap_m"] = deepest
        pm["max_speed"] = float(boundary_speed(snap, g.bounding_radius).max())
        pm["sleeping"] = int(sum(b.is_sleeping for b in scene.bodies))
        result["pymunk"] = pm
        print(f"pymunk: {json.dumps(pm)}", file=sys.stderr, flush=True)
    if args.engines in ("both", "warpgrain"):
        result["load_average_warpgrain"] = list(os.getloadavg())
        wg, state = run_warpgrain(scene, args.t_max)
        snap = state.numpy()
        wg.update(measure(scene, snap["positions"], snap["angles"], gap=args.gap))
        wg["max_speed"] = float(boundary_speed(snap, g.bounding_radius).max())
        result["warpgrain"] = wg
        print(f"warpgrain: {json.dumps(wg)}", file=sys.stderr, flush=True)
    result["load_average_end"] = list(os.getloadavg())
    if "pymunk" in result and "warpgrain" in result:
        pm, wg = result["pymunk"], result["warpgrain"]
        ratio = wg["wall_s"] / pm["wall_s"]
        result["ratio_wall"] = ratio
        result["ratio_cpu"] = wg["cpu_s"] / pm["cpu_s"]
        per_sim = (wg["cpu_s"] / wg["sim_time_s"]) / (pm["cpu_s"] / pm["sim_time_s"])
        result["ratio_per_sim_second_cpu"] = per_sim
        result["d_phi"] = wg["phi"] - pm["phi"]
        result["d_Z"] = wg["Z"] - pm["Z"]
        met = ratio <= GOAL_RATIO and result["ratio_cpu"] <= GOAL_RATIO
        result["verdict"] = (
            f"{'met' if met else 'missed'}: warpgrain {args.preset} takes {ratio:.2f}x pymunk's wall time "
            f"({result['ratio_cpu']:.2f}x its CPU time); goal <= {GOAL_RATIO:g}x"
            + ("" if met else f" (missed by a factor {max(ratio, result['ratio_cpu']) / GOAL_RATIO:.2f})")
        )
    return result


# ================================================================== output
def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file and os.replace."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def _load(r: dict, key: str) -> str:
    return ", ".join(f"{x:.2f}" for x in r.get(key, [])) or "-"


def _code_line(code: dict) -> str:
    modified = code.get("warpgrain_modified")
    return (f"- warpgrain code: `{code.get('warpgrain_path', '?')}` (repository HEAD "
            f"{code.get('repo_head', '?')[:10]}" + (f"; modified: {', '.join(modified)}" if modified else "")
            + ")" + (f"; {code['note']}" if code.get("note") else ""))


def _variant_key(r: dict) -> str:
    ps = r["pymunk_settings"]
    sleep = "on" if math.isfinite(ps["sleep_time_threshold"]) else "off"
    return (f"{r['shape']} dt={ps['dt']:.6g} damping={ps['damping_gamma_per_s']:g} sleep={sleep} "
            f"slop={ps['collision_slop_m']:g} vertices={r['grain']['vertices']}")


def markdown(stored: dict) -> str:
    """The summary of every stored run (``stored["runs"]``, by shape) and pymunk-only variant."""
    runs, variants = stored.get("runs", {}), stored.get("pymunk_variants", {})
    out = [
        "# Peer comparison: warpgrain against pymunk (Chipmunk2D)",
        "",
        "Written by `benchmarks/peer_pymunk.py` (its docstring describes the set-up). Both engines start "
        "from the same 900-grain gas state (the paper's pluviation, seed 0) and stop with the same rest "
        "rule (fastest boundary point < 0.01 m/s for 0.25 s, or t_max). phi and Z of both final packings "
        "come from the same `measure_packing` call (50 m RVE, box walls); Z uses each engine's own contacts "
        "(warpgrain: `Solver.contact_pairs`; pymunk: pairs with an arbiter), Z_gap the same rule for both "
        "(exact polygons closer than the gap). Times exclude set-up and Warp's kernel compilation. "
        f"Ratio = warpgrain / pymunk; goal (issue 6): warpgrain `fast` within {GOAL_RATIO:g}x of "
        "pymunk's time.",
        "",
    ]
    for shape, r in sorted(runs.items()):
        pm, wg = r.get("pymunk", {}), r.get("warpgrain", {})
        ps, ws, gr, mc = r["pymunk_settings"], r["warpgrain_settings"], r["grain"], r["machine"]
        sleep = "on" if math.isfinite(ps["sleep_time_threshold"]) else "off"
        out += [
            f"## {shape}",
            "",
            f"- command: `{r['command']}`",
            f"- machine: {mc['cpu']}, {mc['cores']} cores ({mc['arch']}), shared; Warp device "
            f"`{r['device']}`; pymunk {r['versions']['pymunk']} (Chipmunk {r['versions']['chipmunk']}), "
            f"Warp {r['versions']['warp']}",
            _code_line(r.get("code", {})),
            f"- load average (1, 5, 15 min): before pymunk {_load(r, 'load_average_pymunk')}; before "
            f"warpgrain {_load(r, 'load_average_warpgrain')}; at the end {_load(r, 'load_average_end')}",
            f"- grain: {gr['source']}; {gr['vertices']} vertices, area {gr['area']:.3f} m^2, "
            f"R {gr['R']:.2f}, C {gr['C']:.3f}, A {gr['A']:.3f}; warpgrain boundary nodes {gr['nodes']}",
            f"- pymunk: {ps['pymunk_shape']}, dt {ps['dt']:.6g} s, {ps['iterations']} iterations, damping "
            f"{ps['damping_gamma_per_s']:g}/s on every body (space.damping {ps['space_damping']:.4f}), slop "
            f"{ps['collision_slop_m']:g} m, sleeping {sleep}; pair mu {ps['pair_mu']:.2f}, pair restitution "
            f"{ps['pair_restitution']:.2f}",
            f"- warpgrain: preset `{ws['preset']}` (k_n {ws['k_n']:.0e} kg/s^2, dt_factor "
            f"{ws['dt_factor']:g}, damping {ws['global_damping']:g}/s on touching grains only)",
            "",
            "| engine | wall s | CPU s | sim s | steps | dt s | at rest | phi | phi_clipped | Z | Z_gap "
            "| in RVE |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for name, x in (("pymunk", pm), ("warpgrain", wg)):
            if x:
                out.append(
                    f"| {name} | {x['wall_s']:.1f} | {x['cpu_s']:.1f} | {x['sim_time_s']:.2f} | "
                    f"{x['steps']} | {x['dt']:.3g} | {x['at_rest']} | {x['phi']:.4f} | "
                    f"{x['phi_clipped']:.4f} | {x['Z']:.3f} | {x['Z_gap']:.3f} | {x['n_in_rve']} |"
                )
        out.append("")
        if pm:
            out.append(
                f"pymunk packing: Z by warpgrain's detection {pm['Z_warpgrain_detection']:.3f}; deepest "
                f"overlap {pm['max_overlap_m']:.4f} m; {pm['sleeping']} bodies asleep at the end."
            )
        if "ratio_wall" in r:
            out += [
                "",
                f"Ratio warpgrain / pymunk: wall {r['ratio_wall']:.2f}x, CPU {r['ratio_cpu']:.2f}x, CPU per "
                f"simulated second {r['ratio_per_sim_second_cpu']:.2f}x; phi differs by {r['d_phi']:+.4f}, "
                f"Z by {r['d_Z']:+.3f}.",
                "",
                f"**Verdict:** {r['verdict']}.",
            ]
        out.append("")
    if variants:
        out += [
            "## pymunk alone: sensitivity to its settings",
            "",
            "Same scene and rest rule, pymunk only (`--engines pymunk`); each row its own run.",
            "",
            "| variant | wall s | CPU s | sim s | at rest | phi | Z | Z_gap | deepest overlap m | load avg |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for key, r in sorted(variants.items()):
            x = r["pymunk"]
            out.append(
                f"| {key} | {x['wall_s']:.1f} | {x['cpu_s']:.1f} | {x['sim_time_s']:.2f} | {x['at_rest']} | "
                f"{x['phi']:.4f} | {x['Z']:.3f} | {x['Z_gap']:.3f} | {x['max_overlap_m']:.4f} | "
                f"{_load(r, 'load_average_pymunk')} |"
            )
        out.append("")
        for shape in sorted({r["shape"] for r in variants.values()}):
            phis = [r["pymunk"]["phi"] for r in [*variants.values(), *runs.values()]
                    if r.get("shape") == shape and "pymunk" in r]
            out += [f"pymunk's {shape} phi over these settings and the main run: {min(phis):.4f} - "
                    f"{max(phis):.4f}.", ""]
    out += [
        "## Caveats",
        "",
        "- One seed per shape; phi and Z differences between the engines are single pours, not means.",
        "- The box is shared (see the load averages): wall times include waiting for a core, so the CPU-time "
        "ratio is the steadier number. Both engines run on one core.",
        "- The engines stop at different simulated times (same rest rule): the ratio per simulated second "
        "compares step cost, the plain ratio compares what a user waits for.",
        "",
    ]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", default="convex", choices=["convex", "disk"])
    ap.add_argument("--n", type=int, default=900)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--preset", default="fast", help="warpgrain preset")
    ap.add_argument("--vertices", type=int, default=40, help="vertices of the decimated convex hull")
    ap.add_argument("--pymunk-dt", type=float, default=1.0 / 600.0, help="pymunk time step, s")
    ap.add_argument("--pymunk-damping", type=float, default=0.1,
                    help="pymunk global damping gamma, 1/s (space.damping = exp(-gamma))")
    ap.add_argument("--sleep", action="store_true", help="enable Chipmunk's sleeping (idle 0.25 s)")
    ap.add_argument("--slop", type=float, default=0.01, help="pymunk collision_slop, m")
    ap.add_argument("--gap", type=float, default=0.01,
                    help="m: grains closer than this touch, for Z_gap (the same rule for both engines)")
    ap.add_argument("--check-every", type=int, default=64, help="pymunk steps between rest checks")
    ap.add_argument("--t-max", type=float, default=60.0, help="simulated-time limit, s")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--engines", default="both", choices=["both", "pymunk", "warpgrain"])
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "peer_pymunk.json"))
    ap.add_argument("--md", default=str(ROOT / "benchmarks" / "results" / "peer_pymunk.md"))
    ap.add_argument("--note", default="", help="free text stored with the run (e.g. which code)")
    ap.add_argument("--md-only", action="store_true", help="only rewrite --md from the stored --out")
    ap.add_argument("--no-write", action="store_true", help="print only; leave the result files alone")
    args = ap.parse_args(argv)

    if args.md_only:
        stored = json.loads(Path(args.out).read_text())
        write_atomic(Path(args.md), markdown(stored))
        return stored
    import warp as wp

    wp.config.quiet = True
    wp.init()
    result = run_peer(args)
    print(json.dumps(result, indent=2))
    if not args.no_write and args.engines != "warpgrain":
        out = Path(args.out)
        stored: dict[str, Any] = {"benchmark": "peer_pymunk", "runs": {}, "pymunk_variants": {}}
        if out.exists():
            with contextlib.suppress(json.JSONDecodeError):
                stored = json.loads(out.read_text())
        if args.engines == "both":
            stored.setdefault("runs", {})[args.shape] = result
        else:
            stored.setdefault("pymunk_variants", {})[_variant_key(result)] = result
        write_atomic(out, json.dumps(stored, indent=2) + "\n")
        write_atomic(Path(args.md), markdown(stored))
    return result


if __name__ == "__main__":
    main()
