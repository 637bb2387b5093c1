"""The physics of a simulation (`Material`), the numerics of its solver (`SolverSettings`), and
the named presets that pair them (`Preset`).

NVIDIA Newton keeps materials on the model and solver knobs on the solver; warpgrain does the
same: a `Model` holds the `Material` it simulates (``model.material``: masses, the contact law,
gravity, damping), a `Solver` holds the `SolverSettings` it advances time with
(``solver.settings``: time step, rest rule, tolerances, neighbour list, sleeping, sub-steps).
Where a field goes is decided by what it means: a field belongs to the material if changing it
changes the physics the model represents, i.e. the motion of the grains in the limit of a
perfect integrator; it belongs to the solver if it only changes how well, or how cheaply, that
motion is approximated, or when the solver stops following it.

- Material: density, k_n, k_s, mu, e_n, e_s (the paper's Table 3: the contact law), gravity, and
  the global damping (``global_damping``, ``damping_speed``): a modelling choice, not a numerical
  one: it removes energy from every touching grain at a rate that no time step or tolerance
  changes, so it changes what a collision does (by gamma times the contact time) and how a pile
  rings down. The stiffnesses are physics too, even where they are softened for speed (``"fast"``):
  a softer contact is another material (larger static overlaps, longer contacts), which is why
  the speed-vs-error benchmark measures what softening costs in phi and Z.
- Solver settings: ``dt_factor`` (integration accuracy), the rest rule (``rest_speed``,
  ``rest_time``, ``rest_fraction``: when a run stops, a protocol of the measurement, not a force
  law), ``check_every`` (how often the host looks), the blow-up tolerances (``overlap_tol``,
  ``energy_tol``), the neighbour-list ``skin`` (cost only), sleeping grains (``sleep_speed``,
  ``sleep_time``, ``sleep_force``: an approximation that freezes a slow grain under its last
  load, its error bounded by ``sleep_force``; off in both presets) and ``max_node_step`` (the
  speed limit that sub-steps fast contacts).

A `Model` built from a preset keeps the whole preset (``model.preset``) only so that
``Solver(model)`` gets that preset's settings by default (``Solver(model, settings=...)``
overrides them), and because whether the model's kernels carry sleep code is decided when the
model is built (``model.sleeping``: the preset's ``sleep_speed`` > 0). Only the solver reads the
settings.

Changing fields: ``get_preset("fast").replace(k_n=1e10, dt_factor=0.3)`` changes fields of
either part by name (each is validated again: a bad value is one `UserError` line naming the
field and its allowed range); ``Material(...)`` and ``SolverSettings(...)`` build a part from
scratch, and ``Preset("mine", material, settings)`` pairs them. ``Preset.as_dict()`` is the flat
dict of every field and the name (the form result files and sweep configuration hashes store).

Presets:

- ``"paper"``: Table 3 exactly (density 2650 kg/m^3, k_n = k_s = 1e11 kg/s^2, mu = 0.5,
  e_n = 0.4, e_s = 0.5) with a global damping of touching grains of 1/s (``global_damping``;
  Table 3 does not specify one), so that a pile comes to rest; solver: ``dt_factor`` 0.2 and the
  defaults of `SolverSettings`.
- ``"fast"``: chosen from data by ``benchmarks/speed_vs_error.py`` (README, "Speed and
  accuracy"): the fastest setting whose phi stays within 0.01 of ``"paper"`` on the benchmark's
  three 900-grain scenes: material k_n = k_s = 1e9 kg/s^2 (100x softer; static overlaps in a
  900-grain pile stay below ~0.5 % of a diameter) and solver ``dt_factor`` 0.5 (each step ~25x
  longer than with ``"paper"``), everything else as ``"paper"``. No cheaper setting keeps Z within
  0.1 of ``"paper"`` (Z counted from level-set contacts is ~0.3-0.6 higher with soft contacts), so
  the benchmark's rule fell back to phi alone; the choice is provisional until the convex and
  non-convex scenes have 3 seeds (``tests/test_fast_preset.py`` ties the preset to the committed
  benchmark summary).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace

from warpgrain.errors import UserError


def _check(owner: str, key: str, value: object, need: str, ok: bool) -> None:
    """One validation: raise `UserError` "<owner> <key> must be <need>, got <value>" unless ``ok``."""
    if not ok:
        raise UserError(f"{owner} {key} must be {need}, got {value!r}")


def _number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _positive(owner: str, obj: object, *keys: str) -> None:
    for key in keys:
        v = getattr(obj, key)
        _check(owner, key, v, "a positive finite number", _number(v) and math.isfinite(v) and v > 0)


def _non_negative(owner: str, obj: object, *keys: str, inf_ok: tuple[str, ...] = ()) -> None:
    for key in keys:
        v = getattr(obj, key)
        finite = _number(v) and (math.isfinite(v) or (key in inf_ok and v == math.inf))
        need = "a number >= 0 (inf allowed)" if key in inf_ok else "a finite number >= 0"
        _check(owner, key, v, need, finite and v >= 0)


@dataclass(frozen=True)
class Material:
    """The physics a `Model` simulates: contact law (paper's Table 3), gravity, damping; SI units.

    Stiffnesses are per unit depth (2D), so a force is N/m and k is (N/m)/m = kg/s^2. Every field
    changes the motion of the grains, whatever the solver's settings (see the module docstring).
    """

    density: float = 2650.0
    """Grain density, kg/m^3 (mass per unit depth = density * area)."""
    k_n: float = 1e11
    """Normal contact stiffness, kg/s^2: force per unit depth = k_n * penetration depth."""
    k_s: float = 1e11
    """Tangential (shear) spring stiffness, kg/s^2."""
    mu: float = 0.5
    """Coulomb friction coefficient (grain-grain and grain-wall), dimensionless, >= 0."""
    e_n: float = 0.4
    """Normal coefficient of restitution, dimensionless, in (0, 1]; sets the normal dashpot."""
    e_s: float = 0.5
    """Shear coefficient of restitution, dimensionless, in (0, 1]; sets the tangential dashpot."""
    gravity: float = 9.81
    """Gravitational acceleration, m/s^2, along -y."""
    global_damping: float = 1.0
    """Global damping gamma, 1/s, of grains that touch something: their v and omega decay as
    exp(-gamma t) (free flight is untouched). Contact dashpots damp a settled pile's slowest,
    collective modes only weakly (by the ratio of the mode's frequency to a contact's), and a disk
    of N nodes left on the floor rocks on its facets almost without loss, so without it a pile
    rings for tens of seconds; LS-DEM codes use a global damping for the same reason. Its effect
    on a collision is gamma times the contact time (< 1 %). 0 turns it off. Physics, not numerics:
    it is a force the model applies, the same at any time step."""
    damping_speed: float = math.inf
    """m/s: apply ``global_damping`` only to grains whose fastest boundary point is slower than
    this (e.g. 0.1 to touch nothing but the final ring-down); default (inf): every touching grain."""

    def __post_init__(self) -> None:
        _positive("material parameter", self, "density", "k_n", "k_s")
        _non_negative("material parameter", self, "mu", "gravity", "global_damping", "damping_speed",
                      inf_ok=("damping_speed",))
        for key in ("e_n", "e_s"):
            v = getattr(self, key)
            ok = _number(v) and math.isfinite(v) and 0 < v <= 1
            _check("restitution", key, v, "a number in (0, 1]", ok)

    @property
    def zeta_n(self) -> float:
        """Normal damping ratio from e_n, dimensionless: -ln e / sqrt(pi^2 + ln^2 e) (linear
        spring-dashpot)."""
        return damping_ratio(self.e_n)

    @property
    def zeta_s(self) -> float:
        """Tangential damping ratio from e_s, dimensionless (same relation)."""
        return damping_ratio(self.e_s)

    def as_dict(self) -> dict:
        """Plain dict of the fields."""
        return asdict(self)

    def replace(self, **changes: object) -> Material:
        """Copy with some fields changed (validated again)."""
        return _replace(self, changes)


@dataclass(frozen=True)
class SolverSettings:
    """How a `Solver` approximates the motion: time step, rest rule, tolerances, neighbour list,
    sleeping, sub-steps; SI units. None of these is a force the model applies: each changes only
    how accurately or how cheaply the solver follows the material's physics, or when it stops
    (see the module docstring)."""

    dt_factor: float = 0.2
    """Dimensionless: automatic dt = dt_factor * sqrt(m_crit / max(k_n, k_s)) (see
    `Solver.stable_dt`). Symplectic Euler is stable up to dt_factor = 2 (undamped); 0.2 resolves a
    contact in >= 15 steps."""
    rest_speed: float = 0.01
    """At rest (`warpgrain.sim.solver.quiet`), m/s: the fastest boundary point (|v| + |omega|
    r_bound) of all grains but at most ``rest_fraction`` of them (at least one: a rattler may rock in
    its cage) is slower than this, and so is the rms speed of the whole packing (sqrt(2 KE / total
    mass), which bounds what the exempt grains may carry) ..."""
    rest_time: float = 0.25
    """... continuously for this long, s (converted to ceil(rest_time / dt) steps)."""
    rest_fraction: float = 0.01
    """Fraction of the grains, dimensionless in [0, 1) (rounded down, but at least one grain),
    exempt from the ``rest_speed`` test on their own: rattlers that rock in their cages. The
    rms-speed test still holds them."""
    check_every: int = 64
    """Most steps between two host-side checks (rest, blow-up, neighbour list); a power of two >= 2."""
    overlap_tol: float = 0.2
    """Blow-up, dimensionless: a penetration deeper than this fraction of the smaller equivalent
    diameter."""
    energy_tol: float = 0.05
    """Blow-up, dimensionless: kinetic + gravitational energy above its start value by more than
    this fraction of max(initial kinetic energy, total weight * mean equivalent diameter)."""
    skin: float = 0.2
    """Neighbour-list skin while grains are slow, dimensionless: a fraction of the largest
    bounding radius (`Solver.skin` in m)."""
    sleep_speed: float = 0.0
    """Sleeping grains, opt-in, m/s (0: off, the default; no sleep code is compiled in). A grain
    whose fastest boundary point stays slower than this while in contact for ``sleep_time`` falls
    asleep: its velocity is zeroed and it is no longer integrated; a pair of sleeping grains (and
    a sleeping grain against the walls) keeps its last force without any narrowphase work. It
    wakes when an awake grain touching it moves faster than this, or when the contact load on it
    changes by more than ``sleep_force`` (see there). See `warpgrain.sim.state.SleepState`.
    The model's kernels carry sleep code only if the preset it was built from has
    ``sleep_speed`` > 0 (`Model.sleeping`)."""
    sleep_time: float = 0.25
    """s: how long a grain must stay slower than ``sleep_speed`` (and in contact) to fall asleep."""
    sleep_force: float = 0.1
    """Dimensionless, in units of gravity: a sleeping grain wakes when the contact force and
    torque on it differ from those it fell asleep under by more than would accelerate its fastest
    boundary point at ``sleep_force`` times gravity (|dF| / m + |dT| r_bound / I > sleep_force g).
    While asleep it is held against smaller changes: it is displaced by at most about
    sleep_force m g / k_n from where it should be (1.6e-5 m for a 6 m^2 grain with k_n = 1e9)."""
    max_node_step: float = 1.0
    """Speed limit of a step, dimensionless, in units of the smallest level-set spacing h of the
    model's grain types: `Solver.run` shortens a chunk, and splits its steps into sub-steps
    dt / 2^m (smallest m) only where a boundary point could otherwise move more than
    ``max_node_step * h`` in one step toward something it can touch within the chunk (a listed
    pair's approach speed or a grain's speed near a wall, plus gravity; see
    `warpgrain.sim.solver`), so fast grains cannot tunnel into or through a level set; grains in
    free flight are never sub-stepped. For grains of area 6 m^2 (h = d_eq / 40) it engages for
    pairs meeting faster than ~85-110 m/s with ``"fast"`` (the paper's pour lands at up to
    ~85 m/s), and ~2000 m/s with ``"paper"``."""

    def __post_init__(self) -> None:
        owner = "solver setting"
        _positive(owner, self, "dt_factor", "rest_time", "overlap_tol", "energy_tol", "max_node_step",
                  "sleep_time", "sleep_force")
        _non_negative(owner, self, "rest_speed", "skin", "sleep_speed")
        v = self.rest_fraction
        _check(owner, "rest_fraction", v, "a number in [0, 1)", _number(v) and 0.0 <= v < 1.0)
        ce = self.check_every
        _check(owner, "check_every", ce, "a power of two >= 2",
               isinstance(ce, int) and not isinstance(ce, bool) and ce >= 2 and ce & (ce - 1) == 0)

    def as_dict(self) -> dict:
        """Plain dict of the fields."""
        return asdict(self)

    def replace(self, **changes: object) -> SolverSettings:
        """Copy with some fields changed (validated again)."""
        return _replace(self, changes)


def _replace(obj, changes: dict):
    known = {f.name for f in fields(obj)}
    unknown = sorted(set(changes) - known)
    if unknown:
        raise UserError(f"{type(obj).__name__} has no field {unknown[0]!r}; its fields: "
                        f"{', '.join(f.name for f in fields(obj))}")
    return replace(obj, **changes)


MATERIAL_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(Material))
"""The fields of `Material`, in order."""
SOLVER_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(SolverSettings))
"""The fields of `SolverSettings`, in order."""


@dataclass(frozen=True)
class Preset:
    """A named pair: the `Material` a model simulates and the `SolverSettings` a solver uses.

    ``replace`` changes fields of either part by name, so a variant reads as one call:
    ``get_preset("fast").replace(k_n=1e10, rest_speed=0.02)``.
    """

    name: str = "custom"
    """The preset's name, as results record it ("paper", "fast"; "custom" for one built by hand)."""
    material: Material = field(default_factory=Material)
    """The physics (`Model.material`)."""
    solver: SolverSettings = field(default_factory=SolverSettings)
    """The numerics (`Solver.settings`)."""

    def __post_init__(self) -> None:
        ok = isinstance(self.name, str) and bool(self.name)
        _check("preset", "name", self.name, "a non-empty string", ok)
        if not isinstance(self.material, Material):
            raise UserError(f"preset material must be a Material, got {type(self.material).__name__}")
        if not isinstance(self.solver, SolverSettings):
            raise UserError(f"preset solver must be SolverSettings, got {type(self.solver).__name__}")

    def replace(self, **changes: object) -> Preset:
        """Copy with some fields changed, by name: a `Material` field goes to ``material``, a
        `SolverSettings` field to ``solver``, ``name`` to the name (each part validated again;
        an unknown name is a `UserError` listing the fields). The name is kept unless given."""
        unknown = sorted(set(changes) - set(MATERIAL_FIELDS) - set(SOLVER_FIELDS) - {"name"})
        if unknown:
            raise UserError(
                f"no parameter {unknown[0]!r}; material: {', '.join(MATERIAL_FIELDS)}; "
                f"solver: {', '.join(SOLVER_FIELDS)}; or name"
            )
        mat = {k: v for k, v in changes.items() if k in MATERIAL_FIELDS}
        sol = {k: v for k, v in changes.items() if k in SOLVER_FIELDS}
        return Preset(
            name=str(changes.get("name", self.name)),
            material=replace(self.material, **mat) if mat else self.material,  # type: ignore[arg-type]
            solver=replace(self.solver, **sol) if sol else self.solver,  # type: ignore[arg-type]
        )

    def as_dict(self) -> dict:
        """Flat dict of every field, material then solver, then ``name``: the form result files
        and sweep configuration hashes store (the one `Material` of before issue 17 had exactly
        these keys in this order, so stored hashes and files still match)."""
        return {**self.material.as_dict(), **self.solver.as_dict(), "name": self.name}


def damping_ratio(e: float) -> float:
    """Damping ratio zeta (dimensionless) of a linear spring-dashpot whose restitution coefficient
    is ``e``."""
    if e >= 1.0:
        return 0.0
    le = math.log(e)
    return -le / math.sqrt(math.pi**2 + le * le)


PRESETS: dict[str, Preset] = {
    "paper": Preset("paper", Material(), SolverSettings(dt_factor=0.2)),
    "fast": Preset("fast", Material(k_n=1e9, k_s=1e9), SolverSettings(dt_factor=0.5)),
}
"""Named presets; use `get_preset` to get one."""


def get_preset(name: str | Preset) -> Preset:
    """The preset called ``name`` ("paper" or "fast", any case), or ``name`` itself if it is a
    `Preset` already: the one resolver every layer uses. Raises `UserError` for an unknown name
    (and for a bare `Material`, which says nothing about the solver: pair it with settings in a
    `Preset`, or change a preset's fields with `Preset.replace`)."""
    if isinstance(name, Preset):
        return name
    if isinstance(name, Material):
        raise UserError("a Material alone is not a preset: use Preset(name, material, SolverSettings(...)) "
                        "or get_preset('paper').replace(...)")
    try:
        return PRESETS[str(name).lower()]
    except KeyError:
        raise UserError(f"unknown preset {name!r}; choose one of: {', '.join(sorted(PRESETS))}") from None
