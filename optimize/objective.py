"""What one evaluation of a latent point is, and how its measurements become the value to maximise.

An *evaluator* maps a point z = (z3, z4) of S to a dict of measurements. The real one,
`PackingEvaluator`, decodes the point with the VAE, pours ``n`` identical copies of the grain into
the paper's 64 m x 402 m box and measures the packing fraction ``phi`` and the coordination number
``Z``. Stand-ins (`FunctionEvaluator`) compute the same fields from a formula, so the search, grid,
store and CLI can be tested without a simulation.

Every evaluator is a picklable callable ``evaluator(z, record_path) -> dict`` with a ``config()``
method returning the JSON-able settings that identify its results in the store (two evaluators with
equal configs must give equal results for equal z). It raises
`warpgrain.shape.grain.ShapeError` when the point decodes to no valid grain; the search records
such points with the reason and keeps going.

The objective turns a measurement dict into one float to maximise (`objective_value`):
``phi``, ``Z`` or ``mix`` = ``w * phi / PHI_REF + (1 - w) * Z / Z_REF`` (both terms are
dimensionless and near 1, so ``w`` weighs them fairly).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Protocol

import numpy as np

from optimize.space import subspace_point
from warpgrain.errors import UserError
from warpgrain.experiment.scene import MIN_BOX_WIDTH as MIN_BOX_WIDTH  # re-exported: narrowest box, m
from warpgrain.experiment.scene import VAE_SCENE, size_scene

OBJECTIVES = ("phi", "Z", "mix")
"""Names accepted by ``--objective``."""
PHI_REF = math.pi / (2.0 * math.sqrt(3.0))
"""Hexagonal disk packing fraction 0.9069: the scale of phi in the ``mix`` objective."""
Z_REF = 4.0
"""Isostatic frictionless coordination number in 2D: the scale of Z in the ``mix`` objective."""

VAE_BOX = VAE_SCENE.box
"""The paper's box for the VAE simulations, width x height in m (Table 3)."""
VAE_N_GRAINS = VAE_SCENE.n
"""Grains per pluviation in the paper's VAE simulations (Table 3)."""


class Evaluator(Protocol):
    """One evaluation of a point of S (see the module docstring)."""

    def config(self) -> dict[str, Any]:
        """JSON-able settings that, with z, identify a result in the store."""
        ...

    def __call__(self, z: np.ndarray, record_path: str | None = None) -> dict[str, Any]:
        """Measurements for z (2,) float64; at least ``phi`` and ``Z`` (floats)."""
        ...


def check_objective(objective: str, weight: float = 0.5) -> tuple[str, float]:
    """Validate an objective name and mix weight; raise `UserError` saying how to fix them."""
    if objective not in OBJECTIVES:
        # Accept a lower-case z: people type it.
        if objective == "z":
            objective = "Z"
        else:
            raise UserError(f"unknown objective {objective!r}; choose one of {', '.join(OBJECTIVES)}")
    try:
        w = float(weight)
    except (TypeError, ValueError):
        raise UserError(f"--weight must be a number in [0, 1], got {weight!r}") from None
    if not (math.isfinite(w) and 0.0 <= w <= 1.0):
        raise UserError(f"--weight must be a number in [0, 1], got {weight!r}")
    return objective, w


def objective_value(metrics: dict[str, Any], objective: str, weight: float = 0.5) -> float | None:
    """The value to maximise from a measurement dict, or None for an invalid / non-finite record."""
    if not metrics.get("valid", True):
        return None
    try:
        if objective == "phi":
            v = float(metrics["phi"])
        elif objective == "Z":
            v = float(metrics["Z"])
        elif objective == "mix":
            v = weight * float(metrics["phi"]) / PHI_REF + (1.0 - weight) * float(metrics["Z"]) / Z_REF
        else:
            raise UserError(f"unknown objective {objective!r}; choose one of {', '.join(OBJECTIVES)}")
    except (KeyError, TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


# =============================================================================== the real evaluator
def decode_point(z: np.ndarray, vae_path: str | None = None) -> Any:
    """Decode the point z (2,) of S into a `Grain` (sized at 0.045 m per pixel by the VAE).

    Raises `ShapeError` when the decoded image is no valid grain (pieces, holes, ...).
    """
    from warpgrain.vae.latent import load_vae  # once per process: workers decode many points

    return load_vae(vae_path).decode(subspace_point(float(z[0]), float(z[1])))


_ID_CACHE: dict[tuple[str, int, int], str] = {}


def weights_id(path: str | None) -> str:
    """Identify VAE weights by content (16 hex digits of SHA-256; default: the shipped bundle), so
    retrained weights never reuse old results while a fresh checkout of the same file does."""
    if not path:
        try:
            from warpgrain.vae.latent import DEFAULT_WEIGHTS
        except ImportError:
            return "default"
        path = str(DEFAULT_WEIGHTS)
    if not os.path.isfile(path):
        return f"missing:{os.path.basename(path)}"
    st = os.stat(path)
    key = (os.path.abspath(path), st.st_size, int(st.st_mtime_ns))
    if key not in _ID_CACHE:
        import hashlib

        h = hashlib.sha256()
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        _ID_CACHE[key] = h.hexdigest()[:16]
    return _ID_CACHE[key]


VAE_RVE_DIAMETER = VAE_SCENE.rve_diameter
"""RVE circle diameter of the paper's measurements, m (docs/architecture.md)."""


def scene_for(n: int) -> tuple[tuple[float, float], float]:
    """Box (width, height) m and RVE diameter m for a pour of ``n`` grains.

    The shared sizing law of every pour (`warpgrain.experiment.scene.size_scene`) from the paper's
    VAE scene: at n = 1800 a 64 m x 402 m box and a 50 m RVE; fewer grains get the same scene
    narrowed by sqrt(n / 1800) (width and RVE; the height stays, the top is open), so the settled
    pile keeps the paper's depth-to-width ratio and the RVE stays inside the bulk instead of
    measuring a thin layer on the floor. Never narrower than `MIN_BOX_WIDTH`.
    """
    size = size_scene(n, VAE_SCENE)
    return size.box, size.rve_diameter


@dataclass(frozen=True)
class PackingEvaluator:
    """Decode -> Grain -> pluviation of ``n`` identical grains -> phi, Z (the paper's VAE setup).

    ``box`` (width, height) m and ``rve_diameter`` m default to `scene_for(n)`: the paper's 64 x 402
    box and 50 m RVE at n = 1800, proportionally narrower for fewer grains. Every shape is poured
    with the same ``seed`` (common random numbers: differences between points come from the shape,
    not from the initial gas state).
    """

    n: int = VAE_N_GRAINS
    preset: str = "paper"
    seed: int = 0
    device: str = "cpu"
    box: tuple[float, float] | None = None
    rve_diameter: float | None = None
    vae_path: str | None = None
    t_max: float | None = None
    """Simulated seconds at most per pour (default run_pluviation's 60 s); small values make
    tiny test scenes fast (the pour may then stop before it is at rest: ``at_rest`` False)."""

    @property
    def scene(self) -> tuple[tuple[float, float], float]:
        """(box (width, height) m, RVE diameter m) actually used."""
        box, rve = scene_for(self.n)
        return (tuple(self.box) if self.box is not None else box), (  # type: ignore[return-value]
            float(self.rve_diameter) if self.rve_diameter is not None else rve
        )

    def config(self) -> dict[str, Any]:
        box, rve = self.scene
        return {
            "kind": "vae-pluviation",
            "n": int(self.n),
            "preset": self.preset,
            "seed": int(self.seed),
            "box": [float(box[0]), float(box[1])],
            "rve_diameter": float(rve),
            "vae": weights_id(self.vae_path),
            **({"t_max": float(self.t_max)} if self.t_max is not None else {}),
        }

    def __call__(self, z: np.ndarray, record_path: str | None = None) -> dict[str, Any]:
        grain = decode_point(z, self.vae_path)  # ShapeError for a broken decode
        from warpgrain.experiment.run import run_pluviation
        from warpgrain.sim import Box

        # Without overrides the run layer sizes the scene by the same law (`scene_for`), so box and
        # RVE equal ``config()``'s and the result says "paper" / "narrowed"; with one, both are
        # passed as ``config()`` has them. No shrinking (fit_rve False): a stored value must stay
        # the value at the configured RVE; a circle that leaves the pile is flagged (rve_inside
        # false) and warned about instead.
        box, rve = self.scene
        overridden = self.box is not None or self.rve_diameter is not None
        out = run_pluviation(
            [grain],
            n=int(self.n),
            preset=self.preset,
            seed=int(self.seed),
            device=self.device,
            box=Box(float(box[0]), float(box[1])) if overridden else None,
            record_path=record_path,
            progress=False,
            rve_diameter=float(rve) if overridden else None,
            scene_ref=VAE_SCENE,
            fit_rve=False,
            **({"t_max": float(self.t_max)} if self.t_max is not None else {}),
        )
        metrics = {k: _jsonable(v) for k, v in out.items() if _is_scalar(v)}
        metrics["phi"] = float(out["phi"])
        metrics["Z"] = float(out["Z"])
        metrics["area"] = float(grain.area)
        metrics["vertices"] = np.round(np.asarray(grain.vertices), 6).tolist()
        return metrics


def _is_scalar(v: Any) -> bool:
    return isinstance(v, (bool, int, float, str, np.generic)) or v is None


def _jsonable(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


# =============================================================================== stand-ins
def bump_function(z: np.ndarray) -> float:
    """Smooth test surface on [-4, 4]^2 with its global maximum 1.0 at (2.2, -1.3).

    A wide Gaussian bump (sigma 1.5) plus a lower one (height 0.5, sigma 1.0) at (-2.5, 2.5) to make
    the search choose between two hills. z (2,) -> float.
    """
    z3, z4 = float(z[0]), float(z[1])
    main = math.exp(-((z3 - 2.2) ** 2 + (z4 + 1.3) ** 2) / (2 * 1.5**2))
    side = 0.5 * math.exp(-((z3 + 2.5) ** 2 + (z4 - 2.5) ** 2) / (2 * 1.0**2))
    # The side hill adds ~1e-6 at the main peak; subtract it so the maximum is exactly 1.0 there.
    return main + side - 0.5 * math.exp(-((4.7**2) + (3.8**2)) / 2.0)


BUMP_ARGMAX = np.array([2.2, -1.3])
"""Where `bump_function` peaks."""


def bump_phi(z: np.ndarray) -> float:
    """Stand-in phi: `bump_function` mapped into a phi-like range [0.70, 0.88]; max at `BUMP_ARGMAX`."""
    return 0.70 + 0.18 * bump_function(z)


def bump_coordination(z: np.ndarray) -> float:
    """Stand-in Z: 3 + `bump_function` of -z, in [3, 4]; max at -`BUMP_ARGMAX`."""
    return 3.0 + bump_function(-np.asarray(z, dtype=np.float64))


@dataclass(frozen=True)
class FunctionEvaluator:
    """Stand-in evaluator: ``phi`` and ``Z`` from formulas of z instead of a simulation.

    ``phi_fn`` and ``Z_fn`` map z (2,) to floats; ``invalid`` (optional) maps z to a reason string
    (the point then raises `ShapeError` like a broken decode) or None. ``name`` identifies the
    stand-in in the store; the functions must be module-level to be picklable for worker
    processes. ``calls_path`` (optional) gets one line appended per call, so tests can
    count calls across processes and interrupted runs.

    ``noise_std`` > 0 makes it a noisy stand-in, like a pour: ``phi`` gets Gaussian noise of that
    std and ``Z`` of ``noise_std * Z_REF / PHI_REF`` (the same relative size), drawn from a
    generator seeded by ``seed`` and the bits of z, so a (z, seed) pair always gives the same
    value and another seed another draw (as a pour's seed gives another packing).
    """

    name: str = "bump"
    phi_fn: Callable[[np.ndarray], float] = bump_phi
    Z_fn: Callable[[np.ndarray], float] = bump_coordination
    invalid: Callable[[np.ndarray], str | None] | None = None
    calls_path: str | None = None
    noise_std: float = 0.0
    seed: int = 0

    def config(self) -> dict[str, Any]:
        cfg: dict[str, Any] = {"kind": "function", "name": self.name}
        if self.noise_std > 0:
            cfg.update(noise_std=float(self.noise_std), seed=int(self.seed))
        return cfg

    def __call__(self, z: np.ndarray, record_path: str | None = None) -> dict[str, Any]:
        z = np.asarray(z, dtype=np.float64)
        if self.calls_path:
            with open(self.calls_path, "a") as f:
                f.write(f"{z[0]!r},{z[1]!r}\n")
        if self.invalid is not None:
            reason = self.invalid(z)
            if reason:
                from warpgrain.shape.grain import ShapeError

                raise ShapeError(reason)
        phi, coord = float(self.phi_fn(z)), float(self.Z_fn(z))
        if self.noise_std > 0:
            bits = np.frombuffer(np.ascontiguousarray(z).tobytes(), dtype=np.uint32).tolist()
            e = np.random.default_rng([int(self.seed) & 0xFFFFFFFF, *bits]).standard_normal(2)
            phi += float(self.noise_std * e[0])
            coord += float(self.noise_std * Z_REF / PHI_REF * e[1])
        return {"phi": phi, "Z": coord}


def with_seed(evaluator: Evaluator, seed: int) -> Evaluator:
    """The same evaluator pouring with another ``seed`` (a repeat of a point: another packing).

    Evaluators with a ``seed`` field (`PackingEvaluator`, `FunctionEvaluator`) get a copy with it
    replaced; one without a seed is returned as is (its repeats give the same value)."""
    import dataclasses

    if dataclasses.is_dataclass(evaluator) and any(f.name == "seed" for f in dataclasses.fields(evaluator)):
        return dataclasses.replace(evaluator, seed=int(seed))  # type: ignore[type-var]
    return evaluator


@dataclass(frozen=True)
class GridSurfaceEvaluator:
    """Stand-in evaluator: ``phi`` and ``Z`` interpolated (bicubic spline) from a measured grid.

    ``z3`` (n3,), ``z4`` (n4,): grid axes; ``phi``, ``Z``: (n4, n3) nested tuples, ``[j][i]`` at
    (z3[i], z4[j]), NaN where the decode failed (filled from the nearest valid cell before
    fitting). The benchmark runs the search against this surface instead of new simulations: it
    is noise-free and smooth, unlike real measurements, so it measures the search, not the physics.
    """

    z3: tuple[float, ...]
    z4: tuple[float, ...]
    phi: tuple[tuple[float, ...], ...]
    Z: tuple[tuple[float, ...], ...]
    name: str = "grid-surface"

    def config(self) -> dict[str, Any]:
        import hashlib
        import json

        digest = hashlib.sha256(json.dumps([self.z3, self.z4, self.phi, self.Z]).encode()).hexdigest()[:16]
        return {"kind": "grid-surface", "name": self.name, "grid": digest}

    @cached_property
    def _splines(self) -> tuple[Any, Any]:
        from scipy.interpolate import RectBivariateSpline

        from warpgrain.vae.subspace import fill_nan_nearest

        z3, z4 = np.asarray(self.z3), np.asarray(self.z4)
        try:
            filled = [fill_nan_nearest(np.asarray(m, dtype=np.float64)) for m in (self.phi, self.Z)]
        except ValueError:
            raise UserError("the grid has no valid value to interpolate") from None
        return tuple(RectBivariateSpline(z4, z3, m, kx=3, ky=3) for m in filled)

    def __call__(self, z: np.ndarray, record_path: str | None = None) -> dict[str, Any]:
        sp, sz = self._splines
        z = np.asarray(z, dtype=np.float64)
        return {"phi": float(sp(z[1], z[0])[0, 0]), "Z": float(sz(z[1], z[0])[0, 0])}
