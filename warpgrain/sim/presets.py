"""Material and numerical parameters of a simulation, and the named presets.

`Material` bundles what the contact law needs (the paper's Table 3) with the numerical knobs
(time-step safety factor, rest and blow-up tolerances, neighbour-list skin). Presets:

- ``"paper"``: Table 3 exactly (density 2650 kg/m^3, k_n = k_s = 1e11 kg/s^2, mu = 0.5,
  e_n = 0.4, e_s = 0.5) with ``dt_factor`` 0.2 and a global damping of touching grains of 1/s
  (``global_damping``; Table 3 does not specify one), so that a pile comes to rest.
- ``"fast"``: chosen from data by ``benchmarks/speed_vs_error.py`` (README, "Speed and
  accuracy"): the fastest setting whose phi stays within 0.01 of ``"paper"`` on the benchmark's
  three 900-grain scenes: k_n = k_s = 1e9 kg/s^2 (100x softer; static overlaps in a 900-grain
  pile stay below ~0.5 % of a diameter) and ``dt_factor`` 0.5 (each step ~25x longer than with
  ``"paper"``), everything else as ``"paper"``. No cheaper setting keeps Z within 0.1 of
  ``"paper"`` (Z counted from level-set contacts is ~0.3-0.6 higher with soft contacts), so the
  benchmark's rule fell back to phi alone; the choice is provisional until the convex and
  non-convex scenes have 3 seeds (``tests/test_fast_preset.py`` ties the preset to the
  committed benchmark summary).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

from warpgrain.errors import UserError


@dataclass(frozen=True)
class Material:
    """Contact law (paper's Table 3) and numerical parameters; SI units.

    Stiffnesses are per unit depth (2D), so a force is N/m and k is (N/m)/m = kg/s^2.
    """

    density: float = 2650.0
    """Grain density, kg/m^3 (mass per unit depth = density * area)."""
    k_n: float = 1e11
    """Normal contact stiffness, kg/s^2: force per unit depth = k_n * penetration depth."""
    k_s: float = 1e11
    """Tangential (shear) spring stiffness, kg/s^2."""
    mu: float = 0.5
    """Coulomb friction coefficient (grain-grain and grain-wall)."""
    e_n: float = 0.4
    """Normal coefficient of restitution, in (0, 1]; sets the normal dashpot."""
    e_s: float = 0.5
    """Shear coefficient of restitution, in (0, 1]; sets the tangential dashpot."""
    gravity: float = 9.81
    """Gravitational acceleration, m/s^2, along -y."""
    global_damping: float = 1.0
    """Global damping gamma, 1/s, of grains that touch something: their v and omega decay as
    exp(-gamma t) (free flight is untouched). Contact dashpots damp a settled pile's slowest,
    collective modes only weakly (by the ratio of the mode's frequency to a contact's), and a disk
    of N nodes left on the floor rocks on its facets almost without loss, so without it a pile
    rings for tens of seconds; LS-DEM codes use a global damping for the same reason. Its effect
    on a collision is gamma times the contact time (< 1 %). 0 turns it off."""
    damping_speed: float = math.inf
    """m/s: apply ``global_damping`` only to grains whose fastest boundary point is slower than
    this (e.g. 0.1 to touch nothing but the final ring-down); default: every touching grain."""
    dt_factor: float = 0.2
    """Automatic dt = dt_factor * sqrt(m_crit / max(k_n, k_s)) (see `Solver.stable_dt`).
    Symplectic Euler is stable up to dt_factor = 2 (undamped); 0.2 resolves a contact in >= 15 steps."""
    rest_speed: float = 0.01
    """At rest (`warpgrain.sim.solver.at_rest`), m/s: the fastest boundary point (|v| + |omega|
    r_bound) of all grains but at most ``rest_fraction`` of them (at least one: a rattler may rock in
    its cage) is slower than this, and so is the rms speed of the whole packing (sqrt(2 KE / total
    mass), which bounds what the exempt grains may carry) ..."""
    rest_time: float = 0.25
    """... continuously for this long, s (converted to ceil(rest_time / dt) steps)."""
    rest_fraction: float = 0.01
    """Fraction of the grains (rounded down, but at least one) exempt from the ``rest_speed``
    test on their own: rattlers that rock in their cages. The rms-speed test still holds them."""
    check_every: int = 64
    """Most steps between two host-side checks (rest, blow-up, neighbour list); a power of two."""
    overlap_tol: float = 0.2
    """Blow-up: a penetration deeper than this fraction of the smaller equivalent diameter."""
    energy_tol: float = 0.05
    """Blow-up: kinetic + gravitational energy above its start value by more than this fraction of
    max(initial kinetic energy, total weight * mean equivalent diameter)."""
    skin: float = 0.2
    """Neighbour-list skin as a fraction of the largest bounding radius."""
    sleep_speed: float = 0.0
    """Sleeping grains, opt-in (0: off, the default; no sleep code is compiled in). A grain whose
    fastest boundary point stays slower than this (m/s) while in contact for ``sleep_time`` falls
    asleep: its velocity is zeroed and it is no longer integrated; a pair of sleeping grains (and
    a sleeping grain against the walls) keeps its last force without any narrowphase work. It
    wakes when an awake grain touching it moves faster than this, or when the contact load on it
    changes by more than ``sleep_force`` (see there). See `warpgrain.sim.state.SleepState`."""
    sleep_time: float = 0.25
    """s: how long a grain must stay slower than ``sleep_speed`` (and in contact) to fall asleep."""
    sleep_force: float = 0.1
    """A sleeping grain wakes when the contact force and torque on it differ from those it fell
    asleep under by more than would accelerate its fastest boundary point at ``sleep_force``
    times gravity (|dF| / m + |dT| r_bound / I > sleep_force g). While asleep it is held against
    smaller changes: it is displaced by at most about sleep_force m g / k_n from where it
    should be (1.6e-5 m for a 6 m^2 grain with k_n = 1e9)."""
    max_node_step: float = 1.0
    """Speed limit of a step, in units of the smallest level-set spacing h of the model's grain
    types: `Solver.run` shortens a chunk, and splits its steps into sub-steps dt / 2^m (smallest
    m) only where a boundary point could otherwise move more than ``max_node_step * h`` in one
    step toward something it can touch within the chunk (a listed pair's approach speed or a
    grain's speed near a wall, plus gravity; see `warpgrain.sim.solver`), so fast grains cannot
    tunnel into or through a level set; grains in free flight are never sub-stepped. For grains
    of area 6 m^2 (h = d_eq / 40) it engages for pairs meeting faster than ~85-110 m/s with
    ``"fast"`` (the paper's pour lands at up to ~85 m/s), and ~2000 m/s with ``"paper"``."""
    name: str = "custom"
    """Preset name (informational)."""

    def __post_init__(self) -> None:
        for key in ("density", "k_n", "k_s", "dt_factor", "rest_time", "overlap_tol", "energy_tol",
                    "max_node_step"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise UserError(f"material parameter {key} must be a positive finite number, got {value!r}")
        if not (isinstance(self.rest_fraction, (int, float)) and 0.0 <= self.rest_fraction < 1.0):
            raise UserError(
                f"material parameter rest_fraction must lie in [0, 1), got {self.rest_fraction!r}"
            )
        for key in ("mu", "rest_speed", "skin", "gravity", "global_damping", "damping_speed"):
            value = getattr(self, key)
            number = isinstance(value, (int, float))
            finite = number and (math.isfinite(value) or (key == "damping_speed" and value == math.inf))
            if not (finite and value >= 0):
                raise UserError(f"material parameter {key} must be a finite number >= 0, got {value!r}")
        for key in ("e_n", "e_s"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 < value <= 1):
                raise UserError(f"restitution {key} must lie in (0, 1], got {value!r}")
        ce = self.check_every
        if not (isinstance(ce, int) and ce >= 2 and ce & (ce - 1) == 0):
            raise UserError(f"check_every must be a power of two >= 2, got {ce!r}")
        for key, low in (("sleep_speed", 0.0), ("sleep_time", None), ("sleep_force", None)):
            value = getattr(self, key)
            ok = isinstance(value, (int, float)) and math.isfinite(value)
            if not (ok and (value >= low if low is not None else value > 0)):
                need = "a finite number >= 0" if low is not None else "a positive finite number"
                raise UserError(f"material parameter {key} must be {need}, got {value!r}")

    @property
    def zeta_n(self) -> float:
        """Normal damping ratio from e_n: -ln e / sqrt(pi^2 + ln^2 e) (linear spring-dashpot)."""
        return damping_ratio(self.e_n)

    @property
    def zeta_s(self) -> float:
        """Tangential damping ratio from e_s (same relation)."""
        return damping_ratio(self.e_s)

    def as_dict(self) -> dict:
        """Plain dict of all fields (for result files)."""
        return asdict(self)

    def replace(self, **changes: object) -> Material:
        """Copy with some fields changed (validated again)."""
        return replace(self, **changes)  # type: ignore[arg-type]


def damping_ratio(e: float) -> float:
    """Damping ratio zeta of a linear spring-dashpot whose restitution coefficient is ``e``."""
    if e >= 1.0:
        return 0.0
    le = math.log(e)
    return -le / math.sqrt(math.pi**2 + le * le)


PRESETS: dict[str, Material] = {
    "paper": Material(name="paper"),
    "fast": Material(k_n=1e9, k_s=1e9, dt_factor=0.5, name="fast"),
}
"""Named presets; use `get_preset` to get one."""


def get_preset(name: str | Material) -> Material:
    """The preset called ``name`` ("paper" or "fast"), or ``name`` itself if it is a `Material`
    already: the one resolver every layer uses. Raises `UserError` for unknown names."""
    if isinstance(name, Material):
        return name
    try:
        return PRESETS[str(name).lower()]
    except KeyError:
        raise UserError(f"unknown preset {name!r}; choose one of: {', '.join(sorted(PRESETS))}") from None
