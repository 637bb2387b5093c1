"""`Solver`: advances a `State` in time; stable dt, neighbour lists, rest and blow-up detection.

``Solver.step(state_in, state_out, dt)`` is the only thing that advances time. ``Solver.run``
advances a state in chunks of up to ``SolverSettings.check_every`` steps: each chunk is a fixed sequence
of kernel launches (pair forces, wall forces, integration; then a monitor reduction) recorded
once as a Warp graph (CPU graphs on "cpu", CUDA graphs on "cuda") and replayed, so Python does no
per-step work. After each chunk the host reads ~10 numbers (the monitor) and decides:

- blow-up -> `SimulationUnstable` (NaN or infinite values; a penetration deeper than
  ``overlap_tol`` of the smaller grain's equivalent diameter; kinetic + gravitational energy above
  the start's *total* energy (kinetic + gravitational + elastic, so a run may start mid-collision)
  by more than ``energy_tol`` of max(initial kinetic + elastic energy, total weight * mean
  equivalent diameter): in a dissipative run kinetic + gravitational energy can never exceed the
  start's total; a boundary point moving more than a quarter of the smallest
  equivalent radius in one (sub-)step; a chunk that would need more than 2^10 sub-steps per dt);
- at rest -> stop (`quiet`: all grains but a few rattlers (``rest_fraction``) slower than
  ``rest_speed``, and the rms speed too, at every check for at least ``rest_time``; the clock is
  kept on the state, so a run continued by another call goes on counting);
- neighbour-list rebuild: pairs are listed when their bounding circles come within a skin; the
  list is rebuilt before any grain can have moved half the skin, predicted as displacement so far
  + 2 v_max K dt + g (K dt)^2 for the next K steps (speed may double in a collision; twice a free
  fall from rest); each pair's candidate-node lists (`kernels.pair_nodes`) are rebuilt with it.
  The skin is ``SolverSettings.skin`` bounding radii while grains are slow; a list
  rebuilt while grains fall fast gets a skin that lasts `SKIN_STEPS` steps of the fastest grain
  (up to `MAX_SKIN` radii), so a pour rebuilds every ~5-20 steps instead of every 1-2, and a list
  built that wide is rebuilt at the base skin once the grains have slowed down;
- the next chunk's length (a power of two) from that prediction and from the speed limit;
- speed-limited sub-stepping, only where something needs it: no boundary point may move more
  than ``max_node_move`` = ``SolverSettings.max_node_step`` * (smallest level-set spacing of the grain
  types) per step *toward something it can touch* within the chunk, so a fast grain can neither
  jump deep into (or through) a level set nor meet a contact in too few steps. The monitor
  reports, for chunks of 2^k steps of dt (k < `kernels.N_CLOSE`), the fastest approach speed
  (|v_j - v_i| + |w_i| r_i + |w_j| r_j, or a grain's own speed toward a wall) over the listed
  pairs and walls whose gap that chunk could close (the skin's prediction); a chunk is shortened
  until its pairs obey (v + g tau) dt' <= max_node_move, and only where one step of dt would
  still break it are the steps split into sub-steps dt' = dt / 2^m, m the smallest level that
  satisfies both limits (m <= 10, else `SimulationUnstable`). A grain in free flight, however
  fast, is never sub-stepped; a pair's own collision cannot raise its approach speed
  (restitution <= 1), so the speed limit takes the approach speed as it is, plus gravity. The
  planning is the plain function `plan_chunk` (tested on its own). Every kernel (forces,
  tangential spring history, damping, integration) gets dt'. Time is kept on a grid of
  dt / 2^10, and a chunk at level m starts on a multiple of dt / 2^m, so a run returns to whole
  steps of dt as soon as it can and ``t_max`` is honoured exactly. At the presets' dt this
  engages only for pairs that meet faster than ~85-110 m/s with ``"fast"`` (grains of area 6 m^2),
  and never with ``"paper"`` (~2000 m/s).
  ``State.steps`` and ``RunReport.steps`` count the steps actually taken (a sub-step is a step);
  ``RunReport.substeps`` and ``max_substep_level`` say how many were sub-steps and the finest m.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import warp as wp

from warpgrain.errors import UserError
from warpgrain.sim import kernels as kn
from warpgrain.sim.model import Model
from warpgrain.sim.presets import SolverSettings
from warpgrain.sim.state import ContactState, State

MAX_SUBSTEP_LEVEL = 10
"""`Solver.run` sub-steps down to dt / 2^MAX_SUBSTEP_LEVEL, no further (then it raises)."""


def quiet(
    n_fast: float,
    kinetic_energy: float,
    n_grains: int,
    total_mass: float,
    rest_speed: float,
    rest_fraction: float,
) -> bool:
    """The rest test of one check: at most max(1, floor(``rest_fraction`` * n)) grains have a
    boundary point faster than ``rest_speed`` (m/s; ``n_fast`` counts them), and the rms speed
    sqrt(2 KE / total mass) is below ``rest_speed`` too (KE in J per m depth, mass in kg per m).

    Why both: the first lets a rattler rock in its cage (the old rule, every grain slower than
    rest_speed, never ended on such piles), the second bounds what the exempt grains may carry
    (with one grain it is the old rule, as an energy)."""
    allowed = max(1, math.floor(rest_fraction * n_grains))
    rms = math.sqrt(max(2.0 * kinetic_energy, 0.0) / total_mass) if total_mass > 0 else math.inf
    return n_fast <= allowed and rms < rest_speed


SKIN_STEPS = 16
"""A neighbour list rebuilt while grains move fast gets a skin wide enough for this many steps of
the fastest grain's predicted motion (within [``SolverSettings.skin``, ``MAX_SKIN``])."""
MAX_SKIN = 1.0
"""The widest neighbour skin `Solver.run` builds, in largest bounding radii."""


@dataclass(frozen=True)
class ChunkPlan:
    """What `Solver.run` does next (`plan_chunk`)."""

    level: int = 0
    """Sub-step level m: the chunk's steps are dt / 2^m long."""
    n_steps: int = 0
    """Steps in the chunk (a power of two)."""
    rebuild_skin: float = 0.0
    """> 0: first rebuild the neighbour list with this skin (m), read the monitor again and plan
    again with ``may_rebuild`` False; ``level`` and ``n_steps`` are then not set."""
    problem: str = ""
    """Non-empty: no sub-step level down to dt / 2^MAX_SUBSTEP_LEVEL meets the limits (the run
    stops with `SimulationUnstable`)."""


def reach(speed: float, gravity: float, duration: float) -> float:
    """The prediction every limit of `plan_chunk` uses: a boundary point at ``speed`` m/s moves at
    most (2 v + g t) t in ``duration`` t s (speed may double in a collision; twice a free fall from
    rest)."""
    return (2.0 * speed + gravity * duration) * duration


def plan_chunk(
    *,
    phase_level: int,
    dt: float,
    check_every: int,
    v_max: float,
    v_close: Sequence[float],
    disp: float,
    gravity: float,
    max_node_move: float,
    skin: float,
    base_skin: float,
    max_skin: float,
    may_rebuild: bool,
    steps_left: int | None = None,
    ticks_left: int | None = None,
    ticks_to_callback: int | None = None,
) -> ChunkPlan:
    """The next chunk of `Solver.run`, from the monitor's numbers at the end of the last one.

    ``phase_level``: the finest level whose step the run's time is on (0 on a whole step of ``dt``
    s). ``v_max`` (m/s): the fastest boundary point anywhere. ``v_close[k]``: the fastest approach
    of two boundary points that can meet within 2^k steps of dt (listed pairs and walls,
    `kernels.closing_speed`; non-decreasing in k). ``disp`` (m): the largest displacement since
    the list was built with ``skin`` (m). Limits on the chunk: ``steps_left`` steps,
    ``ticks_left`` and ``ticks_to_callback`` ticks of dt / 2^MAX_SUBSTEP_LEVEL (None: no limit).

    - Speed limit: the longest chunk at the coarsest level m >= ``phase_level`` in which no point
      approaching something it can touch within the chunk moves more than ``max_node_move`` per
      step relative to it, ``(v_close[k] + g tau) dt'`` for a chunk of n steps of dt' lasting
      tau <= 2^k dt. A grain in free flight (nothing within reach) is never sub-stepped, however
      fast; a pair closing fast gets shorter chunks as it nears, and sub-steps only from the
      chunk in which it can meet.
    - Skin: the chunk may not let a grain use up half the skin, ``disp + reach(v_max, g, tau)``;
      if the next two steps could, the list is rebuilt first, with a skin that fits `SKIN_STEPS`
      steps of dt (``2 reach(v_max, g, SKIN_STEPS dt)``, clipped to [``base_skin``,
      ``max_skin``]); a skin wider than twice that need (after a fast fall) is rebuilt narrower.
      Otherwise the chunk is halved until it fits; a chunk of one step that still does not fit
      sub-steps.
    """
    tps = 1 << MAX_SUBSTEP_LEVEL
    top = len(v_close) - 1
    level = int(phase_level)
    half = 0.5 * skin
    while True:
        tick = tps >> level
        step = dt / (1 << level)
        want = min(int(check_every), 1 << top)
        for left in (steps_left, None if ticks_left is None else ticks_left // tick,
                     None if ticks_to_callback is None else ticks_to_callback // tick):
            if left is not None:
                want = min(want, left)
        if want < 1:
            return ChunkPlan(problem=f"no whole step of dt / 2^{level} fits the chunk's limits")
        n = 1 << int(math.floor(math.log2(want)))

        def step_move(n: int, level: int = level, step: float = step) -> float:
            k = max(0, n.bit_length() - 1 - level)  # the chunk lasts at most 2^k steps of dt
            # A pair's own collision cannot raise its approach speed (restitution <= 1): what
            # reaches the chunk's last step is gravity's g tau (a third grain's push is not foreseen).
            return (v_close[k] + gravity * n * step) * step

        while n > 1 and step_move(n) > max_node_move:
            n //= 2
        if step_move(n) > max_node_move:
            if level == MAX_SUBSTEP_LEVEL:
                return ChunkPlan(problem=(
                    f"a boundary point may move {step_move(n):.3g} m per step toward a neighbour "
                    f"even with dt / 2^{MAX_SUBSTEP_LEVEL} sub-steps, more than max_node_move = "
                    f"{max_node_move:.3g} m"))
            level += 1
            continue
        if may_rebuild:
            need = min(max(2.0 * reach(v_max, gravity, SKIN_STEPS * dt), base_skin), max_skin)
            if disp + reach(v_max, gravity, min(n, 2) * step) > half or skin > max(2.0 * need, base_skin):
                return ChunkPlan(rebuild_skin=need)
        while n > 1 and disp + reach(v_max, gravity, n * step) > half:
            n //= 2
        if n == 1 and disp + reach(v_max, gravity, step) > half:
            if level == MAX_SUBSTEP_LEVEL:
                return ChunkPlan(problem=(
                    f"grains move more than half the neighbour skin ({skin:.3g} m) per step even "
                    f"with dt / 2^{MAX_SUBSTEP_LEVEL} sub-steps"))
            level += 1
            continue
        return ChunkPlan(level=level, n_steps=n)


class SimulationUnstable(UserError):  # noqa: N818 - public name
    """The simulation blew up; no numbers from it should be used.

    Attributes: ``step`` (int, the state's step count `State.steps` when detected: checks run every
    few steps), ``grain`` (int or None, the grain index most concerned), ``cause`` (str),
    ``time`` (float, s, the state's time).
    """

    def __init__(self, step: int, grain: int | None, cause: str, time: float = float("nan")) -> None:
        self.step = int(step)
        self.grain = None if grain is None else int(grain)
        self.cause = cause
        self.time = float(time)
        where = f" at grain {self.grain}" if self.grain is not None else ""
        super().__init__(
            f"simulation unstable at step {self.step} (t = {self.time:.6g} s){where}: {cause}; "
            "use a smaller dt (dt_factor) or a lower stiffness"
        )


@dataclass
class RunReport:
    """What a `Solver.run` did."""

    steps: int
    """Steps taken in this run (each sub-step counts as one)."""
    sim_time_s: float
    """Simulated time of this run, s."""
    wall_s: float
    """Wall-clock time of this run, s."""
    at_rest: bool
    """True when the run stopped because the packing came to rest."""
    stop_reason: str
    """"rest", "t_max" or "max_steps"."""
    dt: float
    """Time step, s."""
    steps_per_s: float
    """steps / wall_s."""
    node_checks: float
    """Node-against-grain tests made (nodes that survived the chunk cull), incl. wall tests."""
    node_checks_per_s: float
    """node_checks / wall_s."""
    ls_samples: float
    """Bilinear level-set samples made (nodes inside the other grain's bounding circle)."""
    contacts: int
    """Grain-grain pairs in contact at the last step."""
    contact_patches: float
    """Contact patches (grain-grain and grain-wall) summed over all steps."""
    pair_rebuilds: int
    """Neighbour-list rebuilds during the run."""
    max_speed: float
    """Fastest boundary-point speed at the end, m/s."""
    kinetic_energy: float
    """Kinetic energy at the end, J per m depth."""
    substeps: int = 0
    """Of ``steps``, those taken with a sub-step dt / 2^m (m >= 1) by the speed limit."""
    max_substep_level: int = 0
    """Largest sub-step level m used (0: every step was a full dt)."""
    skipped: float = 0.0
    """Force evaluations skipped because nothing could have changed, summed over steps: grain
    pairs whose grains both sleep, and sleeping grains' wall checks (`SolverSettings.sleep_speed`)."""
    sleeping: int = 0
    """Grains asleep at the end (0 unless the solver settings let grains sleep)."""

    def as_dict(self) -> dict:
        """Plain dict of the fields."""
        return asdict(self)


class _Sequence:
    """A fixed sequence of kernel launches, recorded once as a Warp graph (CPU or CUDA) and
    replayed; where capture is not available the launches are simply issued again."""

    def __init__(self, device: str, record: Callable[[], None], keep: tuple, capture: bool = True) -> None:
        self.keep = keep  # arrays the graph points at must outlive it
        self.record = record
        self.graph = None
        if not capture:
            return
        try:
            with wp.ScopedCapture(device=device) as cap:
                record()
            self.graph = cap.graph
        except Exception:  # no capture here: replay() issues the launches (and raises real errors)
            self.graph = None

    def replay(self) -> None:
        if self.graph is not None:
            wp.capture_launch(self.graph)
        else:
            self.record()


class Solver:
    """Explicit LS-DEM time integration of a `Model`.

    ``settings``: the `SolverSettings` (time step factor, rest rule, tolerances, skin, sleeping,
    speed limit); None: those of the preset the model was built from (``model.preset.solver``),
    so ``Solver(model)`` runs a preset as it was named. The physics comes from ``model.material``.
    ``dt`` None -> `stable_dt`; an explicit dt (s) overrides it. ``record_graphs`` False makes `run`
    issue each chunk's launches from Python instead of replaying them as a recorded graph (same
    results, bit for bit; for measuring what the graphs save, and for debugging a kernel). After a
    run, ``steps_per_s`` and ``node_checks_per_s`` of the last run are attributes too.
    """

    def __init__(
        self,
        model: Model,
        dt: float | None = None,
        record_graphs: bool = True,
        *,
        settings: SolverSettings | None = None,
    ) -> None:
        self.model = model
        if settings is None:
            settings = model.preset.solver
        if not isinstance(settings, SolverSettings):
            raise UserError(f"settings must be SolverSettings (e.g. get_preset('fast').solver), got "
                            f"{type(settings).__name__}")
        if settings.sleep_speed > 0 and not model.sleeping:
            raise UserError("settings.sleep_speed > 0 needs a model built with sleep code: build it from a "
                            "preset whose solver has sleep_speed > 0")
        self.settings: SolverSettings = settings
        """The numerics this solver runs with (the physics is ``model.material``)."""
        self.record_graphs: bool = bool(record_graphs)
        """Replay `run`'s chunks as recorded graphs (False: issue the launches from Python)."""
        self.dt: float = float(dt) if dt is not None else self.stable_dt(model, settings)
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise UserError(f"dt must be a positive number of seconds, got {dt!r}")
        p = settings
        self.rest_steps: int = int(math.ceil(p.rest_time / self.dt))
        dev, F, V2 = model.device, model.k.F, model.k.V2
        n = model.n_grains
        self._force = wp.zeros(n, dtype=V2, device=dev)
        self._torque = wp.zeros(n, dtype=F, device=dev)
        self._overlap = wp.zeros(n, dtype=F, device=dev)
        self._overlap_seen = wp.zeros(n, dtype=F, device=dev)
        self._touching = wp.zeros(n, dtype=wp.int32, device=dev)
        self._scratch_touching = wp.zeros(n, dtype=wp.int32, device=dev)
        self._stats = wp.zeros(kn.N_STATS, dtype=wp.float64, device=dev)
        self._counters = wp.zeros(kn.N_COUNTERS, dtype=wp.float64, device=dev)
        self._pf = wp.zeros((0, 2 * kn.NP, kn.NPF), dtype=F, device=dev)
        self._pn = wp.zeros((0, 2 * kn.NP, kn.NPI), dtype=wp.int32, device=dev)
        self._wpf = wp.zeros((n, kn.NP, kn.NPF), dtype=F, device=dev)
        self._wpn = wp.zeros((n, kn.NP, kn.NPI), dtype=wp.int32, device=dev)
        self._grid: dict[str, wp.array] = {}
        self._grid_cells = 0
        self._seqs: dict = {}
        self._seq_owner: tuple | None = None
        self.skin: float = p.skin * float(model.radii.max())
        """Neighbour-list skin, m, while grains are slow (``SolverSettings.skin``); `run` widens it
        while they move fast (`plan_chunk`), up to ``max_skin``."""
        self.max_skin: float = max(MAX_SKIN * float(model.radii.max()), self.skin)
        """The widest skin `run` builds, m (`MAX_SKIN` bounding radii)."""
        self.max_node_move: float = p.max_node_step * float(model.type_ls_spacing.min())
        """m, the most a boundary point may move in one step of `run` (else it sub-steps)."""
        self.contact_tolerance: float = model.contact_tolerance
        """m: how far the engine's view of a contact can be from the exact polygons' (see
        `Model.contact_tolerance`); a geometric contact count with this gap tolerance sees every
        contact the engine sees."""
        self.steps_per_s = float("nan")
        self.node_checks_per_s = float("nan")
        self.last_report: RunReport | None = None
        self.wake_accel: float = p.sleep_force * model.material.gravity
        """m/s^2: a sleeping grain wakes when its load changes by more than this per unit mass
        (as the acceleration of its fastest boundary point; `SolverSettings.sleep_force`)."""
        k = model.k
        for kernel in (k.pair_forces, k.wall_forces, k.integrate, k.reset_stats, k.monitor, k.closing_speed):
            kernel.module.load(wp.get_device(dev))  # compile now, not inside a graph capture

    # ------------------------------------------------------------------ time step
    @staticmethod
    def stable_dt(model: Model, settings: SolverSettings | None = None) -> float:
        """dt_factor * sqrt(m_crit / max(k_n, k_s)), s: ``dt_factor`` of ``settings`` (default
        ``model.preset.solver``), the stiffnesses of ``model.material``.

        m_crit (`Model.critical_mass`) = min over grain types of 1 / (2 (1/m + r_bound^2 / I)): the
        effective mass of two such grains touching where a normal force has the largest lever arm.
        Symplectic Euler is stable for omega dt < 2 with omega = sqrt(k / m_eff), so dt_factor is
        the fraction of (half) that limit: 0.2 puts >= 15 steps into the shortest contact.
        """
        dt_factor = (model.preset.solver if settings is None else settings).dt_factor
        p = model.material
        return dt_factor * math.sqrt(model.critical_mass / max(p.k_n, p.k_s))

    # ------------------------------------------------------------------ kernels
    def _patch_scratch(self, capacity: int) -> tuple[wp.array, wp.array]:
        """Per-pair patch scratch rows for ``capacity`` pairs (grown, never shrunk)."""
        if self._pf.shape[0] < capacity:
            m = self.model
            cap = int(capacity)
            self._pf = wp.zeros((cap, 2 * kn.NP, kn.NPF), dtype=m.k.F, device=m.device)
            self._pn = wp.zeros((cap, 2 * kn.NP, kn.NPI), dtype=wp.int32, device=m.device)
            self._seqs.clear()  # recorded launches point at the old arrays
        return self._pf, self._pn

    def _launch_forces(
        self,
        s_in: State,
        cs: ContactState,
        dt: float,
        force: wp.array,
        torque: wp.array,
        overlap: wp.array,
        counters: wp.array,
        touching: wp.array,
    ) -> None:
        m = self.model
        k = m.k
        b = cs.active
        F = k.F
        cap = cs.pair_i[b].shape[0]
        pf, pn = self._patch_scratch(cap)
        wp.launch(
            k.pair_forces,
            dim=cap,
            inputs=[
                m.geometry,
                m.grains,
                m.law,
                s_in.positions,
                s_in.rotations,
                s_in.velocities,
                s_in.omegas,
                cs.pair_i[b],
                cs.pair_j[b],
                cs.pair_count[b],
                cs.h_flags[b],
                cs.h_xi[b],
                cs.h_pt[b],
                pf,
                pn,
                F(dt),
                force,
                torque,
                overlap,
                counters,
                touching,
                s_in.sleep.arrays,
                F(self.settings.sleep_speed),
                cs.c_force[b],
                cs.c_torque[b],
                cs.c_valid[b],
                cs.cn_count[b],
                cs.cn_range[b],
                cs.cn_skin[b],
                s_in.angles,
                cs.x_ref,
                cs.a_ref,
            ],
            device=m.device,
        )
        if m.n_walls:
            wp.launch(
                k.wall_forces,
                dim=m.n_grains,
                inputs=[
                    m.geometry,
                    m.grains,
                    m.law,
                    m.wall_point,
                    m.wall_normal,
                    s_in.positions,
                    s_in.rotations,
                    s_in.velocities,
                    s_in.omegas,
                    cs.w_flags,
                    cs.w_xi,
                    cs.w_pt,
                    self._wpf,
                    self._wpn,
                    F(dt),
                    force,
                    torque,
                    overlap,
                    counters,
                    touching,
                    s_in.sleep.arrays,
                    cs.wc_force,
                    cs.wc_torque,
                    cs.wc_valid,
                ],
                device=m.device,
            )

    def _launch_step(self, s_in: State, s_out: State, dt: float) -> None:
        m = self.model
        k = m.k
        F = k.F
        self._launch_forces(
            s_in, s_in.contacts, dt, self._force, self._torque, self._overlap, self._counters, self._touching
        )
        damp = 1.0 / (1.0 + m.material.global_damping * dt)
        wp.launch(
            k.integrate,
            dim=m.n_grains,
            inputs=[
                m.grains,
                m.gravity,
                s_in.positions,
                s_in.angles,
                s_in.velocities,
                s_in.omegas,
                self._force,
                self._torque,
                self._touching,
                F(damp),
                F(m.material.damping_speed),
                F(dt),
                s_in.rotations,
                s_in.sleep.arrays,
                F(self.settings.sleep_speed),
                F(self.settings.sleep_time),
                F(self.wake_accel),
                s_out.positions,
                s_out.angles,
                s_out.velocities,
                s_out.omegas,
                s_out.rotations,
            ],
            device=m.device,
        )

    def _launch_monitor(self, s: State) -> None:
        m = self.model
        wp.launch(m.k.reset_stats, dim=1, inputs=[self._stats], device=m.device)
        wp.launch(
            m.k.monitor,
            dim=m.n_grains,
            inputs=[
                m.grains,
                m.gravity,
                s.positions,
                s.velocities,
                s.omegas,
                s.contacts.x_ref,
                self._overlap,
                self._overlap_seen,
                m.k.F(self.settings.rest_speed),
                m.wall_point,
                m.wall_normal,
                m.k.F(self.dt),
                self._stats,
            ],
            device=m.device,
        )
        cs = s.contacts
        if cs.built:
            b = cs.active
            wp.launch(
                m.k.closing_speed,
                dim=cs.pair_i[b].shape[0],
                inputs=[m.grains, m.gravity, s.positions, s.velocities, s.omegas, cs.pair_i[b], cs.pair_j[b],
                        cs.pair_count[b], m.k.F(self.dt), self._stats],
                device=m.device,
            )

    def _read_stats(self, s: State) -> np.ndarray:
        self._launch_monitor(s)
        return self._stats.numpy().copy()

    # ------------------------------------------------------------------ broadphase
    def _ensure_grid(self, n_cells: int) -> None:
        dev = self.model.device
        n = self.model.n_grains
        if not self._grid:
            self._grid["cell_of"] = wp.zeros(n, dtype=wp.int32, device=dev)
            self._grid["sorted"] = wp.zeros(n, dtype=wp.int32, device=dev)
        if n_cells > self._grid_cells:
            cap = int(n_cells * 1.25) + 16
            for key in ("cell_count", "cell_start", "cell_fill"):
                self._grid[key] = wp.zeros(cap, dtype=wp.int32, device=dev)
            self._grid_cells = cap

    def build_pairs(self, state: State, skin: float | None = None) -> int:
        """Rebuild ``state.contacts``' neighbour list from the current positions (keeping the
        tangential history of pairs that stay listed). Returns the number of listed pairs."""
        m = self.model
        k = m.k
        F = k.F
        cs = state.contacts
        skin = self.skin if skin is None else float(skin)
        n = m.n_grains
        pos = state.positions.numpy().reshape(-1, 2)
        if not np.all(np.isfinite(pos)):
            bad = int(np.nonzero(~np.all(np.isfinite(pos), axis=1))[0][0])
            raise SimulationUnstable(state.steps, bad, "non-finite position", state.time)
        lo = pos.min(axis=0)
        hi = pos.max(axis=0)
        cell = 2.0 * float(m.radii.max()) + skin
        span = np.maximum(hi - lo, 1e-9)
        max_cells = 4 * n + 64
        while (int(span[0] / cell) + 1) * (int(span[1] / cell) + 1) > max_cells:
            cell *= 1.5
        nx = int(span[0] / cell) + 1
        ny = int(span[1] / cell) + 1
        self._ensure_grid(nx * ny)
        g = self._grid
        dev = m.device
        g["cell_count"].zero_()
        g["cell_fill"].zero_()
        origin = wp.vec2d(float(lo[0]), float(lo[1]))
        wp.launch(
            k.grid_assign,
            dim=n,
            inputs=[state.positions, origin, 1.0 / cell, nx, ny, g["cell_of"], g["cell_count"]],
            device=dev,
        )
        wp.utils.array_scan(g["cell_count"], g["cell_start"], inclusive=False)
        wp.launch(
            k.grid_scatter,
            dim=n,
            inputs=[g["cell_of"], g["cell_start"], g["cell_fill"], g["sorted"]],
            device=dev,
        )
        nb = 1 - cs.active
        common = [
            state.positions,
            m.grains.radius,
            F(skin),
            g["cell_of"],
            g["cell_start"],
            g["cell_count"],
            g["sorted"],
            nx,
            ny,
        ]
        wp.launch(k.pair_count, dim=n, inputs=[*common, cs.counts[nb]], device=dev)
        wp.utils.array_scan(cs.counts[nb], cs.offsets[nb], inclusive=False)
        total = int(cs.offsets[nb].numpy()[-1] + cs.counts[nb].numpy()[-1])
        if total > cs.pair_i[nb].shape[0]:
            self._grow(cs, nb, total)
        wp.launch(
            k.pair_fill,
            dim=n,
            inputs=[
                *common,
                cs.offsets[nb],
                cs.counts[nb],
                cs.pair_i[nb].shape[0],
                cs.pair_i[nb],
                cs.pair_j[nb],
                cs.pair_count[nb],
            ],
            device=dev,
        )
        if k.node_lists:
            cs.cn_skin[nb].fill_(skin)
            wp.launch(
                k.pair_nodes,
                dim=cs.pair_i[nb].shape[0],
                inputs=[m.geometry, m.grains, state.positions, state.rotations, cs.pair_i[nb], cs.pair_j[nb],
                        cs.pair_count[nb], F(skin), cs.cn_count[nb], cs.cn_range[nb]],
                device=dev,
            )
        a = cs.active
        if cs.built:
            wp.launch(
                k.remap_history,
                dim=cs.pair_i[nb].shape[0],
                inputs=[
                    cs.pair_i[nb],
                    cs.pair_j[nb],
                    cs.pair_count[nb],
                    cs.offsets[a],
                    cs.counts[a],
                    cs.pair_j[a],
                    cs.h_flags[a],
                    cs.h_xi[a],
                    cs.h_pt[a],
                    cs.c_force[a],
                    cs.c_torque[a],
                    cs.c_valid[a],
                    cs.h_flags[nb],
                    cs.h_xi[nb],
                    cs.h_pt[nb],
                    cs.c_force[nb],
                    cs.c_torque[nb],
                    cs.c_valid[nb],
                ],
                device=dev,
            )
        else:
            cs.h_flags[nb].zero_()
            cs.c_valid[nb].zero_()
            cs.w_flags.zero_()
            cs.wc_valid.zero_()
        cs.active = nb
        cs.n_pairs = total
        cs.skin = skin
        cs.built = True
        cs.builds += 1
        wp.copy(cs.x_ref, state.positions)
        wp.copy(cs.a_ref, state.angles)
        return total

    def _grow(self, cs: ContactState, b: int, total: int) -> None:
        cs.resize(b, int(total * 1.3) + 16)
        self._seqs.clear()  # recorded launches point at the old arrays

    def _ensure_contacts(self, state: State) -> None:
        cs = state.contacts
        if not cs.built:
            self.build_pairs(state)
            return
        st = self._read_stats(state)
        self._check_finite(st, state)
        if st[kn.STAT_DISP] + 2.0 * st[kn.STAT_VMAX] * self.dt + 1e-12 > 0.5 * cs.skin:
            self.build_pairs(state)

    # ------------------------------------------------------------------ stepping
    def step(self, state_in: State, state_out: State, dt: float | None = None) -> None:
        """Advance one step from ``state_in`` to ``state_out`` (distinct states of this model).

        The neighbour list is checked (and rebuilt if needed) first, which costs a host sync per
        call; `run` avoids that by checking every few steps.
        """
        if state_out is state_in:
            raise UserError("step needs two distinct states (state_in -> state_out)")
        dt = self.dt if dt is None else float(dt)
        state_out.contacts = state_in.contacts
        state_out.sleep = state_in.sleep
        self._ensure_contacts(state_in)
        self._launch_step(state_in, state_out, dt)
        state_out.time = state_in.time + dt
        state_out.steps = state_in.steps + 1

    def _sequence(self, state: State, twin: State, n_steps: int, level: int = 0) -> _Sequence:
        cs = state.contacts
        self._patch_scratch(cs.pair_i[cs.active].shape[0])  # allocate before any capture
        owner = (id(state), id(twin), id(cs), id(state.sleep))
        if owner != self._seq_owner:
            self._seqs.clear()
            self._seq_owner = owner
        key = (n_steps, level, cs.active, cs.pair_i[cs.active].ptr)
        seq = self._seqs.get(key)
        if seq is None:
            dt = self.dt / (1 << level)  # sub-step of level m: exact (a power of two)

            def record() -> None:
                a, b = state, twin
                for _ in range(n_steps):
                    self._launch_step(a, b, dt)
                    a, b = b, a
                self._launch_monitor(a)

            seq = _Sequence(self.model.device, record, keep=(state, twin, cs), capture=self.record_graphs)
            self._seqs[key] = seq
        return seq

    def _twin(self, state: State) -> State:
        twin = getattr(state, "_twin", None)
        if twin is None or twin.model is not state.model:
            twin = state.twin()
            state._twin = twin  # type: ignore[attr-defined]
        twin.contacts = state.contacts
        twin.sleep = state.sleep
        return twin

    def _check_finite(self, st: np.ndarray, state: State) -> None:
        if st[kn.STAT_NAN] > 0:
            snap = state.numpy()
            bad = ~(
                np.all(np.isfinite(snap["positions"]), axis=1)
                & np.all(np.isfinite(snap["velocities"]), axis=1)
                & np.isfinite(snap["omegas"])
                & np.isfinite(snap["angles"])
            )
            grain = int(np.nonzero(bad)[0][0]) if bad.any() else None
            raise SimulationUnstable(state.steps, grain, "NaN or infinite position or velocity", state.time)

    def _check(
        self, st: np.ndarray, state: State, e0: float, e_scale: float, steps: int, dt: float | None = None
    ) -> None:
        p = self.settings
        dt = self.dt if dt is None else dt
        self._check_finite(st, state)
        if st[kn.STAT_OVERLAP] > p.overlap_tol:
            seen = self._overlap_seen.numpy()
            grain = int(np.argmax(seen))
            raise SimulationUnstable(
                steps,
                grain,
                f"overlap {st[kn.STAT_OVERLAP]:.3g} of a grain diameter (limit overlap_tol {p.overlap_tol})",
                state.time,
            )
        r_min = 0.5 * float(self.model.type_d_eq.min())
        if st[kn.STAT_VMAX] * dt > 0.25 * r_min:
            grain = self._fastest(state)
            raise SimulationUnstable(
                steps,
                grain,
                f"a boundary point moves {st[kn.STAT_VMAX] * dt:.3g} m per step, more than a quarter of "
                f"the smallest grain radius ({r_min:.3g} m)",
                state.time,
            )
        e = st[kn.STAT_KE] + st[kn.STAT_PE]
        if e - e0 > p.energy_tol * e_scale:
            raise SimulationUnstable(
                steps,
                self._fastest(state),
                f"energy grew by {(e - e0) / e_scale:.3g} of its scale (limit energy_tol = {p.energy_tol})",
                state.time,
            )

    @staticmethod
    def _monitored(st: np.ndarray, state: State) -> dict:
        """The monitor's numbers that `plan_chunk` reads."""
        close = st[kn.STAT_VCLOSE : kn.STAT_VCLOSE + kn.N_CLOSE]
        return {"v_max": float(st[kn.STAT_VMAX]), "v_close": tuple(float(v) for v in close),
                "disp": float(st[kn.STAT_DISP]), "skin": state.contacts.skin}

    def _fastest(self, state: State) -> int:
        snap = state.numpy()
        speed = np.hypot(*snap["velocities"].T) + np.abs(snap["omegas"]) * self.model.radii
        return int(np.argmax(np.nan_to_num(speed, nan=np.inf)))

    def run(
        self,
        state: State,
        t_max: float | None = None,
        max_steps: int | None = None,
        until_rest: bool = True,
        callback: Callable[[State, int, float], None] | None = None,
        callback_every: int | None = None,
    ) -> RunReport:
        """Advance ``state`` in place until at rest (if ``until_rest``), for ``t_max`` s of simulated
        time or ``max_steps`` steps, whichever comes first. ``callback(state, step, t)`` is called
        every ``callback_every`` steps of dt (``step``: steps of dt from the start of this run,
        i.e. (t - t_start) / dt, which is the steps taken unless some were sub-stepped;
        t = state.time; ``state.steps`` counts the steps actually taken).

        Where a boundary point could move more than ``max_node_move`` in one step, the steps are
        split into sub-steps dt / 2^m (see the module docstring); ``max_steps`` counts sub-steps
        as steps, ``t_max`` is simulated time either way.

        Raises `SimulationUnstable` on blow-up (never returns numbers from a blown-up run).
        """
        m = self.model
        p = self.settings
        g = m.material.gravity
        if t_max is None and max_steps is None and not until_rest:
            raise UserError("run needs a stop: t_max, max_steps or until_rest=True")
        # Time is counted in ticks of dt / 2^MAX_SUBSTEP_LEVEL, so sub-steps add up exactly.
        tps = 1 << MAX_SUBSTEP_LEVEL  # ticks per step of dt
        limit_n: int | None = None  # steps taken (sub-steps count one each)
        limit_t: int | None = None  # ticks
        if max_steps is not None:
            if int(max_steps) < 0:
                raise UserError(f"max_steps must be >= 0, got {max_steps!r}")
            limit_n = int(max_steps)
        if t_max is not None:
            if not (isinstance(t_max, (int, float)) and math.isfinite(t_max) and t_max >= 0):
                raise UserError(f"t_max must be a non-negative number of seconds, got {t_max!r}")
            limit_t = int(math.ceil(t_max / self.dt - 1e-9)) * tps
        if callback is not None and not callback_every:
            callback_every = p.check_every
        if callback_every is not None and int(callback_every) < 1:
            raise UserError(f"callback_every must be >= 1, got {callback_every!r}")
        cb_t = int(callback_every) * tps if callback is not None else 0

        t_wall = time.perf_counter()
        twin = self._twin(state)
        if not state.contacts.built:
            self.build_pairs(state)
        builds0 = state.contacts.builds
        self._counters.zero_()
        st = self._read_stats(state)
        self._check_finite(st, state)
        # the elastic energy stored in the start's contacts may come back as kinetic energy
        el0 = self.elastic_energy(state)
        e0 = st[kn.STAT_KE] + st[kn.STAT_PE] + el0
        d_mean = float(np.mean(m.type_d_eq[m.type_of_grain]))
        total_mass = float(m.masses.sum())
        e_scale = max(st[kn.STAT_KE] + el0, total_mass * g * d_mean, 1e-300)

        done_t = 0  # ticks simulated in this run
        done_n = 0  # steps taken in this run
        substeps = 0
        max_level = 0
        # ticks since the first of the consecutive quiet checks (-1: not quiet now), from the state
        rest_acc = int(round(state.rest_clock / self.dt * tps)) if state.rest_clock >= 0 else -1
        at_rest = False
        while (limit_n is None or done_n < limit_n) and (limit_t is None or done_t < limit_t):
            # A chunk at level m starts on a multiple of dt / 2^m (where the last one left off).
            phase = done_t % tps
            plan_args = {
                "phase_level": 0 if phase == 0 else MAX_SUBSTEP_LEVEL - ((phase & -phase).bit_length() - 1),
                "dt": self.dt,
                "check_every": p.check_every,
                "gravity": g,
                "max_node_move": self.max_node_move,
                "base_skin": self.skin,
                "max_skin": self.max_skin,
                "steps_left": None if limit_n is None else limit_n - done_n,
                "ticks_left": None if limit_t is None else limit_t - done_t,
                "ticks_to_callback": cb_t - done_t % cb_t if callback is not None else None,
            }
            plan = plan_chunk(**plan_args, **self._monitored(st, state), may_rebuild=True)
            if plan.rebuild_skin > 0:
                self.build_pairs(state, skin=plan.rebuild_skin)
                st = self._read_stats(state)
                plan = plan_chunk(**plan_args, **self._monitored(st, state), may_rebuild=False)
            if plan.problem:
                raise SimulationUnstable(state.steps, self._fastest(state), plan.problem, state.time)
            level, n_steps = plan.level, plan.n_steps
            tick = tps >> level
            dt = self.dt / (1 << level)
            if n_steps == 1:
                self._launch_step(state, twin, dt)
                for a, b in (
                    (state.positions, twin.positions),
                    (state.angles, twin.angles),
                    (state.velocities, twin.velocities),
                    (state.omegas, twin.omegas),
                    (state.rotations, twin.rotations),
                ):
                    wp.copy(a, b)
                st = self._read_stats(state)
            else:
                self._sequence(state, twin, n_steps, level).replay()
                st = self._stats.numpy().copy()
            done_t += n_steps * tick
            done_n += n_steps
            if level:
                substeps += n_steps
                max_level = max(max_level, level)
            state.steps += n_steps
            state.time += n_steps * dt
            self._check(st, state, e0, e_scale, state.steps, dt)
            if quiet(st[kn.STAT_NFAST], st[kn.STAT_KE], m.n_grains, total_mass, p.rest_speed,
                     p.rest_fraction):
                rest_acc = 0 if rest_acc < 0 else rest_acc + n_steps * tick
                if until_rest and rest_acc >= self.rest_steps * tps:
                    at_rest = True
            else:
                rest_acc = -1
            if callback is not None and done_t % cb_t == 0:
                callback(state, done_t // tps, state.time)
            if at_rest:
                break
        state.rest_clock = rest_acc * self.dt / tps if rest_acc >= 0 else -1.0
        if at_rest:
            stop = "rest"
        elif limit_n is not None and done_n >= limit_n:
            stop = "max_steps"
        else:
            stop = "t_max"

        wall = time.perf_counter() - t_wall
        cnt = self._counters.numpy()
        cs = state.contacts
        flags = cs.h_flags[cs.active].numpy()[: cs.n_pairs]
        report = RunReport(
            steps=done_n,
            sim_time_s=(done_t / tps) * self.dt,
            wall_s=wall,
            at_rest=at_rest,
            stop_reason=stop,
            dt=self.dt,
            steps_per_s=done_n / wall if wall > 0 else float("nan"),
            node_checks=float(cnt[kn.COUNT_TESTS]),
            node_checks_per_s=float(cnt[kn.COUNT_TESTS]) / wall if wall > 0 else float("nan"),
            ls_samples=float(cnt[kn.COUNT_SAMPLES]),
            contacts=int(np.count_nonzero(flags)),
            contact_patches=float(cnt[kn.COUNT_CONTACTS]),
            pair_rebuilds=cs.builds - builds0,
            max_speed=float(st[kn.STAT_VMAX]),
            kinetic_energy=float(st[kn.STAT_KE]),
            substeps=substeps,
            max_substep_level=max_level,
            skipped=float(cnt[kn.COUNT_SKIPPED]),
            sleeping=int(np.count_nonzero(state.sleeping())) if m.sleeping else 0,
        )
        self.steps_per_s = report.steps_per_s
        self.node_checks_per_s = report.node_checks_per_s
        self.last_report = report
        return report

    # ------------------------------------------------------------------ queries
    def _detect(self, state: State) -> tuple[ContactState, np.ndarray, wp.array, wp.array]:
        """Contacts of ``state`` as they are now, on scratch buffers (no effect on the run):
        the scratch ContactState, the float64 work counters of one force evaluation, and its
        contact forces and torques (dt = 0: no tangential spring history; the dashpots act at the
        state's velocities)."""
        m = self.model
        scratch = State(
            m,
            state.positions,
            state.angles,
            state.velocities,
            state.omegas,
            ContactState(m, capacity=state.contacts.capacity),
            state.rotations,
        )
        self.build_pairs(scratch, skin=0.0)
        cs = scratch.contacts
        dev, F, V2 = m.device, m.k.F, m.k.V2
        n = m.n_grains
        force = wp.zeros(n, dtype=V2, device=dev)
        torque = wp.zeros(n, dtype=F, device=dev)
        overlap = wp.zeros(n, dtype=F, device=dev)
        counters = wp.zeros(kn.N_COUNTERS, dtype=wp.float64, device=dev)
        self._launch_forces(scratch, cs, 0.0, force, torque, overlap, counters, self._scratch_touching)
        return cs, counters.numpy().copy(), force, torque

    def contact_forces(self, state: State) -> tuple[np.ndarray, np.ndarray]:
        """Contact forces (n, 2) N/m and torques (n,) N m/m on each grain in ``state`` now (grain
        and wall contacts; normal springs and dashpots at the state's velocities, no tangential
        spring history), float64 copies. No effect on a run."""
        _, _, force, torque = self._detect(state)
        return force.numpy().astype(np.float64).reshape(-1, 2), torque.numpy().astype(np.float64)

    def contact_pairs(self, state: State) -> np.ndarray:
        """(m, 2) int64: distinct grain pairs (i < j) whose shapes overlap in ``state`` now."""
        cs = self._detect(state)[0]
        b = cs.active
        k = cs.n_pairs
        flags = cs.h_flags[b].numpy()[:k]
        sel = flags != 0
        pairs = np.stack([cs.pair_i[b].numpy()[:k][sel], cs.pair_j[b].numpy()[:k][sel]], axis=1)
        return pairs.astype(np.int64)

    def elastic_energy(self, state: State) -> float:
        """Elastic energy of the normal springs of ``state``'s contacts now, J per m depth."""
        return float(self._detect(state)[1][kn.COUNT_ELASTIC])

    def energy(self, state: State) -> dict[str, float]:
        """Energies of ``state``, J per m depth: ``kinetic`` (translation + rotation),
        ``potential`` (gravity, zero at y = 0), ``elastic`` (normal springs, k_n delta^2 / 2 per
        contact; tangential springs are not counted) and ``total`` (their sum)."""
        snap = state.numpy()
        m = self.model
        v2 = np.sum(snap["velocities"] ** 2, axis=1)
        ke = 0.5 * float(np.sum(m.masses * v2 + m.inertias * snap["omegas"] ** 2))
        pe = float(np.sum(m.masses * m.material.gravity * snap["positions"][:, 1]))
        el = self.elastic_energy(state)
        return {"kinetic": ke, "potential": pe, "elastic": el, "total": ke + pe + el}
