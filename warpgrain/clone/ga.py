"""Granular cloning: a DEAP genetic algorithm that deforms an ellipse until its (R, C, A) hit a target.

The method is the paper's Sect. 2.1 (its numbers in ``docs/architecture.md``), every number a `CloneParams`
field with the paper's value as default:

- start: ``n_points`` = 8 points equally spaced (in arc length) on an ellipse of the target aspect
  ratio and area ``start_area`` = 300; ``population`` = 50 copies of it;
- an individual is the (K, 2) array of the points in polar form ``(r, theta)`` about the origin;
  the shape is the periodic interpolating cubic spline through them (chord-length parametrised,
  ``n_spline`` = 500 samples, the same curve `Grain.from_curve` draws);
- each generation: pairwise tournament selection, crossover of consecutive pairs with p = 0.2
  (each point swapped with p = 0.5), mutation of an individual with p = 0.5 and of each of its points
  with p = 0.5 by dr ~ N(0, 1), dtheta ~ N(0, 0.05);
- cost (eq. 4) = (R - R_t)^2 + (C - C_t)^2 + (A - A_t)^2 + 100 per corner with r_i / r_max < 0.08
  + 100 if the curve self-intersects + 100 if two opposite points are closer than 7 (at area 300);
- stop at 500 generations or when the best cost is below 5e-4.

DEAP supplies the individuals, fitness, toolbox and hall of fame. The operators are our own,
registered in the toolbox, for two reasons: DEAP's stock operators draw from the global `random`
module (we want one seeded `numpy` stream per call that neither reads nor disturbs global state),
and the cost of all changed individuals of a generation is computed in ONE batched call of the
shape module (`batch_spline`, `batch_descriptors` (which also reports `batch_self_intersects`),
`batch_bottleneck`).
Individuals that no operator changed keep their (valid) DEAP fitness, so they are never re-costed.

The descriptors reported for the result are ``describe(grain)`` of the returned grain itself, and
``converged`` is decided on them (the GA's batched value is only trusted as a trigger), so a report
never claims more than the grain delivers.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from deap import base, creator, tools

from warpgrain.errors import UserError
from warpgrain.shape.descriptors import CORNER_WINDOW, N_POINTS, SHARP_RATIO
from warpgrain.shape.grain import Grain, ShapeError, periodic_spline, principal_frame, rotation
from warpgrain.shape.validity import BOTTLENECK_AREA, BOTTLENECK_DISTANCE

# DEAP's creator registers classes globally; guard so that re-imports (tests, workers) are silent.
if not hasattr(creator, "WarpgrainFitnessMin"):
    creator.create("WarpgrainFitnessMin", base.Fitness, weights=(-1.0,))
if not hasattr(creator, "WarpgrainIndividual"):
    creator.create("WarpgrainIndividual", np.ndarray, fitness=creator.WarpgrainFitnessMin)

Individual = creator.WarpgrainIndividual
"""DEAP individual: an (K, 2) float64 ndarray of polar control points (r [GA length units], theta [rad])."""

INVALID_COST = 1.0e9
"""Cost given to a shape whose descriptors are not finite (degenerate curve)."""


@dataclass(frozen=True)
class CloneParams:
    """Every number of the cloning GA; defaults are the paper's (Sect. 2.1; docs/architecture.md).

    Lengths are in the GA's own units (the start ellipse has area ``start_area``); the returned
    grain is rescaled to ``grain_area`` m^2.
    """

    n_points: int = 8
    """Control points on the start ellipse (the paper's 'scale' of about d/10)."""
    start_area: float = BOTTLENECK_AREA
    """Area of the start ellipse, GA units^2 (the paper's 300); also the reference area of
    ``bottleneck_distance``, as in the paper (`warpgrain.shape.validity.BOTTLENECK_AREA`)."""
    population: int = 50
    """Individuals per generation."""
    mutation_pb: float = 0.5
    """Probability that an individual is mutated."""
    mutation_point_pb: float = 0.5
    """Probability that each point of a mutated individual moves."""
    sigma_r: float = 1.0
    """Standard deviation of the radial step dr, GA units."""
    sigma_theta: float = 0.05
    """Standard deviation of the polar-angle step dtheta, rad."""
    crossover_pb: float = 0.2
    """Probability that a pair of consecutive individuals is crossed."""
    crossover_point_pb: float = 0.5
    """Probability that each point is swapped between two crossed individuals."""
    tournament_size: int = 2
    """Individuals per selection tournament (2: the paper's pairwise elimination)."""
    max_generations: int = 500
    """Generation cap; not converged by then means converged = False."""
    tolerance: float = 5.0e-4
    """Convergence: best cost strictly below this."""
    n_spline: int = N_POINTS
    """Samples of the periodic spline through the control points (cost and returned grain); the
    descriptors' 500 points, so `describe` takes the GA's curve as its points unchanged."""
    corner_window: int = CORNER_WINDOW
    """A corner is a curvature-radius minimum over this many samples ahead and behind."""
    sharp_ratio: float = SHARP_RATIO
    """A corner with r_i / r_max below this is 'sharp' and penalised."""
    sharp_penalty: float = 100.0
    """Cost per sharp corner."""
    self_intersection_penalty: float = 100.0
    """Cost if the curve self-intersects."""
    bottleneck_distance: float = BOTTLENECK_DISTANCE
    """Two opposite boundary points closer than this (at area ``start_area``; scaled with the
    shape's size, so the test is scale-free) make a bottleneck."""
    bottleneck_penalty: float = 100.0
    """Cost if the curve has a bottleneck."""
    grain_area: float = 6.0
    """Area of the returned grain, m^2 (6 m^2: the paper's (R, C, A) simulations)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and math.isfinite(v)):
                raise UserError(f"CloneParams.{f.name} must be a finite number, got {v!r}")
        ints = {"n_points": 3, "population": 2, "tournament_size": 1, "n_spline": 16, "corner_window": 1}
        for name, lo in ints.items():
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < lo:
                raise UserError(f"CloneParams.{name} must be an integer >= {lo}, got {getattr(self, name)}")
        if self.max_generations < 0 or int(self.max_generations) != self.max_generations:
            raise UserError(
                f"CloneParams.max_generations must be an integer >= 0, got {self.max_generations}"
            )
        for name in ("mutation_pb", "mutation_point_pb", "crossover_pb", "crossover_point_pb"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise UserError(f"CloneParams.{name} is a probability in [0, 1], got {getattr(self, name)}")
        for name in ("start_area", "grain_area", "tolerance", "bottleneck_distance"):
            if not getattr(self, name) > 0:
                raise UserError(f"CloneParams.{name} must be > 0, got {getattr(self, name)}")
        for name in ("sigma_r", "sigma_theta", "sharp_ratio"):
            if getattr(self, name) < 0:
                raise UserError(f"CloneParams.{name} must be >= 0, got {getattr(self, name)}")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of all fields (JSON-serialisable)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CloneParams:
        """Inverse of `to_dict`; unknown keys are refused."""
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise UserError(f"unknown CloneParams fields: {sorted(unknown)}")
        return cls(**d)


@dataclass(frozen=True)
class CloneReport:
    """What one `clone` call achieved. Descriptors are ``describe()`` of the returned grain."""

    target: tuple[float, float, float]
    """Requested (R, C, A)."""
    R: float
    """Achieved roundness."""
    C: float
    """Achieved convexity."""
    A: float
    """Achieved aspect ratio."""
    cost: float
    """Cost (eq. 4) of the returned grain: squared descriptor errors + penalties."""
    generations: int
    """Generations run (0: the start ellipse already met the tolerance)."""
    converged: bool
    """True when ``cost < tolerance``."""
    seed: int
    """Seed of the run; the same seed gives the same grain."""
    wall_s: float
    """Wall-clock time of the call, s."""
    evaluations: int
    """Number of shapes whose cost was computed (unchanged individuals are not re-costed)."""
    n_sharp: int
    """Corners of the returned grain with r_i / r_max below ``sharp_ratio``."""
    self_intersects: bool
    """Whether the returned grain's spline self-intersects."""
    bottleneck: bool
    """Whether the returned grain has a bottleneck."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the CLI prints it)."""
        d = asdict(self)
        d["target"] = list(self.target)
        return d


# ============================================================================ target / start shape
def check_target(target: Any) -> tuple[float, float, float]:
    """Validate an (R, C, A) target: three finite numbers in [0, 1]; raises `UserError` otherwise."""
    try:
        values = [float(v) for v in target]
    except (TypeError, ValueError):
        raise UserError(f"target must be three numbers (R, C, A), got {target!r}") from None
    if len(values) != 3:
        raise UserError(f"target must be three numbers (R, C, A), got {len(values)}")
    for name, v in zip("RCA", values, strict=True):
        if not math.isfinite(v):
            raise UserError(f"target {name} is {v}; give a number in [0, 1]")
        if not 0.0 <= v <= 1.0:
            raise UserError(f"target {name} = {v} is outside [0, 1]; R, C and A all lie in [0, 1]")
    if values[2] == 0.0:
        raise UserError("target A = 0 is a line, not a grain; give an aspect ratio in (0, 1]")
    return values[0], values[1], values[2]


def start_ellipse(aspect: float, params: CloneParams) -> np.ndarray:
    """Polar control points (K, 2) = (r, theta) of the start shape.

    ``n_points`` points equally spaced in arc length on the ellipse of axis ratio b/a = ``aspect``
    and area ``start_area``, the first one on the major axis (+x), counter-clockwise.
    """
    a = math.sqrt(params.start_area / (math.pi * aspect))
    b = aspect * a
    t = np.linspace(0.0, 2.0 * np.pi, 4097)
    x, y = a * np.cos(t), b * np.sin(t)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    k = params.n_points
    tk = np.interp(np.arange(k) * s[-1] / k, s, t)
    xk, yk = a * np.cos(tk), b * np.sin(tk)
    theta = np.unwrap(np.arctan2(yk, xk))
    return np.stack([np.hypot(xk, yk), theta], axis=1)


def polar_to_cartesian(polar: np.ndarray) -> np.ndarray:
    """(..., K, 2) polar (r, theta) -> (..., K, 2) Cartesian (x, y), same length unit."""
    r, th = polar[..., 0], polar[..., 1]
    return np.stack([r * np.cos(th), r * np.sin(th)], axis=-1)


# ============================================================================ cost (batched)
@dataclass(frozen=True)
class CostTerms:
    """Cost (eq. 4) of a batch of B shapes and its terms; every array is (B,)."""

    cost: np.ndarray
    """float64: total cost (``INVALID_COST`` where a descriptor is not finite)."""
    R: np.ndarray
    """float64: roundness."""
    C: np.ndarray
    """float64: convexity."""
    A: np.ndarray
    """float64: aspect ratio."""
    n_sharp: np.ndarray
    """int: corners with r_i / r_max < ``sharp_ratio``."""
    self_intersects: np.ndarray
    """bool: the curve crosses itself."""
    bottleneck: np.ndarray
    """bool: two opposite points closer than the (size-scaled) bottleneck distance."""


def curve_costs(curves: np.ndarray, target: tuple[float, float, float], params: CloneParams) -> CostTerms:
    """Cost (eq. 4) of B closed curves (B, M, 2) (dense samples, any length unit) in one batched pass.

    The bottleneck threshold is ``bottleneck_distance * sqrt(area / start_area)`` per curve, so that
    it means the paper's 7 at area 300 at any grain size.
    """
    from warpgrain.shape import descriptors, validity

    curves = np.asarray(curves, dtype=np.float64)
    d = descriptors.batch_descriptors(
        curves, corner_window=int(params.corner_window), sharp_ratio=float(params.sharp_ratio)
    )
    R = np.asarray(d["R"], dtype=np.float64)
    C = np.asarray(d["C"], dtype=np.float64)
    A = np.asarray(d["A"], dtype=np.float64)
    n_sharp = np.asarray(d["n_sharp"]).astype(np.int64)
    area = np.abs(np.asarray(d["area"], dtype=np.float64))
    si = np.asarray(d["self_intersects"], dtype=bool)  # batch_self_intersects, found with the hull
    # The paper's distance 7 holds at area 300; scale it with the shape's size (B,).
    threshold = params.bottleneck_distance * np.sqrt(area / params.start_area)
    threshold = np.where(np.isfinite(threshold), threshold, 0.0)
    bn = np.asarray(validity.batch_bottleneck(curves, threshold), dtype=bool)
    R_t, C_t, A_t = target
    cost = (
        (R - R_t) ** 2
        + (C - C_t) ** 2
        + (A - A_t) ** 2
        + params.sharp_penalty * n_sharp
        + params.self_intersection_penalty * si
        + params.bottleneck_penalty * bn
    )
    cost = np.where(np.isfinite(cost), cost, INVALID_COST)
    return CostTerms(cost=cost, R=R, C=C, A=A, n_sharp=n_sharp, self_intersects=si, bottleneck=bn)


def population_costs(
    control_points: np.ndarray, target: tuple[float, float, float], params: CloneParams
) -> CostTerms:
    """Cost of B candidate shapes from their Cartesian control points (B, K, 2), one batched call:
    spline (``n_spline`` samples each), descriptors, self-intersection and bottleneck tests."""
    from warpgrain.shape import descriptors

    # Degenerate candidates (all points together, zero area) are normal in a GA: they get NaN
    # descriptors and hence INVALID_COST, without floating-point warnings.
    with np.errstate(all="ignore"):
        cp = np.asarray(control_points, dtype=np.float64)
        curves = descriptors.batch_spline(cp, n=int(params.n_spline))
        return curve_costs(curves, target, params)


# ============================================================================ grain from control points
def grain_from_control_points(
    control_points: np.ndarray,
    params: CloneParams | None = None,
    area: float | None = None,
    meta: dict | None = None,
) -> Grain:
    """The grain bounded by the periodic spline through Cartesian ``control_points`` (K, 2), scaled to
    ``area`` m^2 (default ``params.grain_area``).

    Its boundary is `Grain.from_curve` with ``params.n_spline`` samples: the curve the GA costed.
    ``meta["control_points"]`` holds the control points moved into the grain's local frame and
    scale, so ``Grain.from_curve(meta["control_points"], n_samples)`` redraws the same boundary.
    """
    params = CloneParams() if params is None else params
    cp = np.asarray(control_points, dtype=np.float64)
    n = int(params.n_spline)
    target_area = float(params.grain_area if area is None else area)
    grain = Grain.from_curve(cp, n_samples=n).scaled_to_area(target_area)
    # The same rigid motion + scale from_polygon / scaled_to_area applied to the curve, for the points.
    curve = periodic_spline(cp, n)
    centroid, angle = principal_frame(curve)
    f = math.sqrt(target_area / abs(_shoelace(curve)))
    cp_local = (cp - centroid) @ rotation(-angle).T * f
    info = dict(meta or {})
    info["control_points"] = cp_local.tolist()
    info["spline_samples"] = n
    return grain.with_resolution(meta=info)


def _shoelace(v: np.ndarray) -> float:
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def grain_costs(
    grain: Grain, target: tuple[float, float, float], params: CloneParams
) -> tuple[dict, CostTerms]:
    """``describe(grain)`` and the cost terms of the grain's own boundary.

    The squared errors use ``describe()``'s R, C, A, so the returned cost is the cost of exactly the
    descriptors a user of the grain will measure; the penalty terms come from the batched validity
    path on the grain's boundary (``describe`` does not count sharp corners).
    """
    from warpgrain.shape.descriptors import describe

    desc = describe(grain)
    terms = curve_costs(np.asarray(grain.vertices)[None], target, params)
    R_t, C_t, A_t = target
    err = (desc["R"] - R_t) ** 2 + (desc["C"] - C_t) ** 2 + (desc["A"] - A_t) ** 2
    pen = terms.cost[0] - ((terms.R[0] - R_t) ** 2 + (terms.C[0] - C_t) ** 2 + (terms.A[0] - A_t) ** 2)
    cost = float(err + pen) if math.isfinite(err + pen) else INVALID_COST
    return desc, CostTerms(
        cost=np.array([cost]),
        R=np.array([desc["R"]]),
        C=np.array([desc["C"]]),
        A=np.array([desc["A"]]),
        n_sharp=terms.n_sharp,
        self_intersects=terms.self_intersects,
        bottleneck=terms.bottleneck,
    )


# ============================================================================ DEAP operators
def _clone(ind: np.ndarray) -> np.ndarray:
    """Copy an individual with its fitness (cheaper than DEAP's default deepcopy)."""
    new = np.ndarray.copy(ind).view(Individual)
    new.fitness = creator.WarpgrainFitnessMin()
    # The weighted values themselves: what setting ``values`` would store (cost * -1, exact).
    new.fitness.wvalues = ind.fitness.wvalues
    return new


def _costs(population: list) -> np.ndarray:
    """The costs (B,) of evaluated individuals: -wvalues, which is ``fitness.values`` (weight -1)."""
    return -np.array([ind.fitness.wvalues[0] for ind in population])


def _select_pairwise(population: list, k: int, rng: np.random.Generator, size: int) -> list:
    """Tournament selection: ``k`` winners, each the lowest-cost of ``size`` random individuals."""
    costs = _costs(population)
    entrants = rng.integers(len(population), size=(k, size))
    winners = entrants[np.arange(k), np.argmin(costs[entrants], axis=1)]
    return [population[i] for i in winners]


def _mate(ind1: np.ndarray, ind2: np.ndarray, swap: np.ndarray) -> bool:
    """Swap the points ``swap`` (K,) bool between two individuals; True if either changed."""
    if not swap.any():
        return False
    changed = not np.array_equal(ind1[swap], ind2[swap])
    tmp = ind1[swap].copy()
    ind1[swap] = ind2[swap]
    ind2[swap] = tmp
    return changed


def _mutate(ind: np.ndarray, step: np.ndarray) -> bool:
    """Add the polar ``step`` (K, 2) (zero rows for points left alone); True if anything moved."""
    if not step.any():
        return False
    ind += step
    return True


def make_toolbox(params: CloneParams, rng: np.random.Generator) -> base.Toolbox:
    """DEAP toolbox with the paper's operators drawing from ``rng`` (select, mate, mutate, clone)."""
    tb = base.Toolbox()
    tb.register("clone", _clone)
    tb.register("select", _select_pairwise, rng=rng, size=int(params.tournament_size))
    tb.register("mate", _mate)
    tb.register("mutate", _mutate)
    return tb


def _evaluate(
    individuals: list, target: tuple[float, float, float], params: CloneParams
) -> int:
    """Give every individual without a valid fitness its cost, in one batched call. Identical
    invalid individuals are costed once. Returns the number of shapes costed."""
    todo = [ind for ind in individuals if not ind.fitness.valid]
    if not todo:
        return 0
    # Identical individuals (equal values; + 0.0 makes -0.0 and 0.0 one key) are costed once, in
    # order of first appearance (each shape's cost does not depend on the others in the batch).
    first: dict[bytes, int] = {}
    rows: list[np.ndarray] = []
    inverse: list[int] = []
    for ind in todo:
        key = (np.asarray(ind) + 0.0).tobytes()
        j = first.get(key)
        if j is None:
            j = first[key] = len(rows)
            rows.append(np.asarray(ind))
        inverse.append(j)
    uniq = np.stack(rows)  # (n, K, 2) polar
    cart = polar_to_cartesian(uniq)
    try:
        costs = population_costs(cart, target, params).cost
    except ShapeError:
        # A degenerate curve in the batch (e.g. a singular spline system): cost the shapes one by
        # one so that only the culprit gets INVALID_COST. Rare, so the slow path is fine.
        costs = np.empty(len(uniq))
        for k in range(len(uniq)):
            try:
                costs[k] = population_costs(cart[k : k + 1], target, params).cost[0]
            except ShapeError:
                costs[k] = INVALID_COST
    for ind, j in zip(todo, inverse, strict=True):
        ind.fitness.values = (float(costs[j]),)
    return len(uniq)


# ============================================================================ the GA
def clone(
    target: tuple[float, float, float], seed: int = 0, params: CloneParams | None = None
) -> tuple[Grain, CloneReport]:
    """Grow a grain whose (R, C, A) match ``target`` with the paper's genetic algorithm.

    ``target``: (R, C, A), each in [0, 1] (A > 0); NaN or out-of-range raises `UserError`.
    ``seed``: integer; the same seed and params give the same grain.
    ``params``: the GA's numbers (default: the paper's, `CloneParams()`).
    Returns the best grain found, scaled to ``params.grain_area`` m^2 (control points in
    ``grain.meta``), and a `CloneReport`. An unreachable target is not an error: the run stops at
    ``params.max_generations`` with ``converged = False`` and the best grain so far.
    """
    t0 = time.perf_counter()
    target = check_target(target)
    params = CloneParams() if params is None else params
    if not isinstance(params, CloneParams):
        raise UserError("params must be a CloneParams")
    try:
        seed = int(seed)
    except (TypeError, ValueError):
        raise UserError(f"seed must be an integer, got {seed!r}") from None
    rng = np.random.default_rng(seed)
    tb = make_toolbox(params, rng)
    P, K = int(params.population), int(params.n_points)

    start = Individual(start_ellipse(target[2], params))
    population = [tb.clone(start) for _ in range(P)]
    evaluations = _evaluate(population, target, params)
    hof = tools.HallOfFame(1, similar=np.array_equal)
    hof.update(population)

    generations = 0
    verified: tuple[Grain, dict, CostTerms] | None = None
    while True:
        best = hof[0]
        if best.fitness.values[0] < params.tolerance:
            # The batched cost says converged: confirm on the grain a user gets.
            grain, desc, terms = _finish(best, target, seed, params)
            if terms.cost[0] < params.tolerance:
                verified = (grain, desc, terms)
                break
            # Disagreement at the tolerance's edge: the grain's own cost wins; keep searching.
            for ind in population:
                if np.array_equal(ind, best):
                    ind.fitness.values = (float(terms.cost[0]),)
            hof.clear()
            hof.update(population)
        if generations >= params.max_generations:
            break
        generations += 1

        offspring = [tb.clone(ind) for ind in tb.select(population, P)]
        # Crossover of consecutive pairs; then mutation. All random numbers for the generation are
        # drawn at once (fixed order, so a seed fixes the run).
        n_pairs = P // 2
        cx_pair = rng.random(n_pairs) < params.crossover_pb
        cx_swap = rng.random((n_pairs, K)) < params.crossover_point_pb
        mut_ind = rng.random(P) < params.mutation_pb
        mut_pt = rng.random((P, K)) < params.mutation_point_pb
        steps = rng.normal(0.0, 1.0, (P, K, 2)) * np.array([params.sigma_r, params.sigma_theta])
        steps *= (mut_ind[:, None] & mut_pt)[..., None]
        for i in np.flatnonzero(cx_pair):
            a, b = offspring[2 * i], offspring[2 * i + 1]
            if tb.mate(a, b, cx_swap[i]):
                del a.fitness.values
                del b.fitness.values
        for i in np.flatnonzero(mut_ind):
            if tb.mutate(offspring[i], steps[i]):
                del offspring[i].fitness.values
        evaluations += _evaluate(offspring, target, params)
        population = offspring
        hof.update([population[int(np.argmin(_costs(population)))]])  # the first of the best

    if verified is None:
        try:
            verified = _finish(hof[0], target, seed, params)
        except ShapeError:
            verified = _finish(start, target, seed, params)  # the valid start ellipse
    grain, desc, terms = verified
    cost = float(terms.cost[0])
    report = CloneReport(
        target=target,
        R=float(desc["R"]),
        C=float(desc["C"]),
        A=float(desc["A"]),
        cost=cost,
        generations=generations,
        converged=bool(cost < params.tolerance),
        seed=seed,
        wall_s=time.perf_counter() - t0,
        evaluations=int(evaluations),
        n_sharp=int(terms.n_sharp[0]),
        self_intersects=bool(terms.self_intersects[0]),
        bottleneck=bool(terms.bottleneck[0]),
    )
    grain.meta.update(
        {"target": list(target), "seed": seed, "R": report.R, "C": report.C, "A": report.A,
         "cost": cost, "converged": report.converged, "source": "warpgrain.clone"}
    )
    return grain, report


def _finish(
    ind: np.ndarray, target: tuple[float, float, float], seed: int, params: CloneParams
) -> tuple[Grain, dict, CostTerms]:
    cp = polar_to_cartesian(np.asarray(ind, dtype=np.float64))
    grain = grain_from_control_points(cp, params, meta={"control_points_ga": cp.tolist()})
    desc, terms = grain_costs(grain, target, params)
    return grain, desc, terms
