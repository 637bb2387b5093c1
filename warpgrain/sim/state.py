"""`State`: everything that changes with time (poses, velocities, contact history, sleep).

The contact history lives in a `ContactState` and the sleep bookkeeping in a `SleepState`, which
the two states a solver alternates between share: a DEM needs the history of one time level only,
so they are advanced in place by each step (each pair's or grain's thread owns its slots, so this
is race-free). `State.copy()` deep-copies them.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warpgrain.errors import UserError
from warpgrain.sim import kernels as kn


class ContactState:
    """Neighbour (pair) list and tangential contact history, double-buffered for rebuilds.

    Buffer ``active`` (0 or 1) is the live one; a rebuild writes the other and flips ``active``.
    Per buffer b (capacity P pairs, n grains):

    - ``pair_i[b]``, ``pair_j[b]``: (P,) int32, grain indices, i < j, sorted by i.
    - ``pair_count[b]``: (1,) int32, number of valid pairs.
    - ``offsets[b]``, ``counts[b]``: (n,) int32, pairs of grain i are offsets[i] .. + counts[i].
    - ``h_flags[b]``: (P,) int32, bit s set = history slot s in use (patch s in contact).
    - ``h_xi[b]``: (P, H) float, m: tangential spring elongation of each slot.
    - ``h_pt[b]``: (P, H) vec2, m: contact point of each slot in grain i's body frame.
    - sleeping scenes only (else length 0): ``c_force[b]`` (P,) vec2 N/m, force on grain i of a
      pair whose grains both sleep; ``c_torque[b]`` (P,) vec2 N m/m, torques on i and j;
      ``c_valid[b]`` (P,) int32, 1 = cached force valid (evaluated with both asleep).
    - candidate-node lists ("node_lists" scenes only, else length 0; `kernels.pair_nodes`, rebuilt
      with the list): ``cn_count[b]`` (P, 2) int32, ranges in use per direction (0: nodes of
      pair_i in pair_j's level set, 1: the other way round); ``cn_range[b]`` (P, 2, 2 R) int32,
      [begin, end) local node indices of each range, ascending (R = `kernels.NODE_RANGES`);
      ``cn_skin[b]`` (1,) float, m: how far the two grains of a pair may have moved together
      (|dx| + |dtheta| r_bound each, since the build) for the lists to hold (the list's skin).

    Not double-buffered (indexed by grain and wall, never remapped):
    ``w_flags`` (n * W,) int32, ``w_xi`` (n * W, H) m, ``w_pt`` (n * W, H) vec2 m (body frame);
    sleeping scenes only: ``wc_force`` (n,) vec2 N/m, ``wc_torque`` (n,) N m/m, ``wc_valid`` (n,)
    int32, the walls' force on a sleeping grain.
    ``x_ref``: (n,) vec2d m, positions at the last build (for the skin rule), and ``a_ref``: (n,)
    float64 rad, angles then (for the candidate-node lists' check).

    H = ``history_width``: NS slots for frictional scenes, 0 for frictionless ones (which carry no
    tangential history).
    """

    def __init__(self, model, capacity: int | None = None) -> None:
        self.model = model
        n = model.n_grains
        dev = model.device
        F, V2 = model.k.F, model.k.V2
        if capacity is None:
            capacity = self.estimate_capacity(model)
        capacity = int(max(capacity, 16))
        self.capacity = capacity
        self.active = 0
        self.n_pairs = 0
        self.built = False
        self.builds = 0
        self.skin = 0.0
        """m: the skin the list was last built with (`Solver.build_pairs`)."""
        self.history_width = kn.NS if model.k.frictional else 0
        self.pair_count = [wp.zeros(1, dtype=wp.int32, device=dev) for _ in range(2)]
        self.offsets = [wp.zeros(n, dtype=wp.int32, device=dev) for _ in range(2)]
        self.counts = [wp.zeros(n, dtype=wp.int32, device=dev) for _ in range(2)]
        for key in self.PAIR_ARRAYS:
            setattr(self, key, [None, None])
        for b in range(2):
            self.resize(b, capacity)
        nw = max(model.n_walls, 1)
        hw = self.history_width
        nc = n if model.k.sleeping else 0
        self.w_flags = wp.zeros(n * nw, dtype=wp.int32, device=dev)
        self.w_xi = wp.zeros((n * nw, hw), dtype=F, device=dev)
        self.w_pt = wp.zeros((n * nw, hw), dtype=V2, device=dev)
        self.wc_force = wp.zeros(nc, dtype=V2, device=dev)
        self.wc_torque = wp.zeros(nc, dtype=F, device=dev)
        self.wc_valid = wp.zeros(nc, dtype=wp.int32, device=dev)
        self.x_ref = wp.zeros(n, dtype=wp.vec2d, device=dev)
        self.a_ref = wp.zeros(n, dtype=wp.float64, device=dev)

    PAIR_ARRAYS = ("pair_i", "pair_j", "h_flags", "h_xi", "h_pt", "c_force", "c_torque", "c_valid",
                   "cn_count", "cn_range", "cn_skin")
    """The per-pair arrays of a buffer (capacity P each)."""

    def resize(self, b: int, capacity: int) -> None:
        """(Re)allocate buffer ``b``'s per-pair arrays for ``capacity`` pairs, zeroed (the pair
        list of that buffer is lost: only for the buffer a rebuild is about to write)."""
        m = self.model
        dev, F, V2 = m.device, m.k.F, m.k.V2
        cap = int(capacity)
        hw = self.history_width
        nc = cap if m.k.sleeping else 0
        self.pair_i[b] = wp.zeros(cap, dtype=wp.int32, device=dev)
        self.pair_j[b] = wp.zeros(cap, dtype=wp.int32, device=dev)
        self.h_flags[b] = wp.zeros(cap, dtype=wp.int32, device=dev)
        self.h_xi[b] = wp.zeros((cap, hw), dtype=F, device=dev)
        self.h_pt[b] = wp.zeros((cap, hw), dtype=V2, device=dev)
        self.c_force[b] = wp.zeros(nc, dtype=V2, device=dev)
        self.c_torque[b] = wp.zeros(nc, dtype=V2, device=dev)
        self.c_valid[b] = wp.zeros(nc, dtype=wp.int32, device=dev)
        nl = cap if m.k.node_lists else 0
        self.cn_count[b] = wp.zeros((nl, 2), dtype=wp.int32, device=dev)
        self.cn_range[b] = wp.zeros((nl, 2, 2 * kn.NODE_RANGES), dtype=wp.int32, device=dev)
        self.cn_skin[b] = wp.zeros(1, dtype=F, device=dev)
        self.capacity = max(a.shape[0] for a in self.pair_i if a is not None)

    @staticmethod
    def estimate_capacity(model) -> int:
        """Pairs the list can hold: for each grain, the neighbours whose centres fit in a circle of
        radius 2 r_max + skin at packing fraction 1, halved (i < j), plus a margin. The skin is
        the model's preset's (``model.preset.solver.skin``); a solver with a wider one grows the
        list when it rebuilds it."""
        r_max = float(model.radii.max())
        skin = model.preset.solver.skin * r_max
        a_min = min(g.area for g in model.grain_types)
        per_grain = np.pi * (2 * r_max + skin) ** 2 / a_min / 2.0
        n = model.n_grains
        return int(min(n * (n - 1) // 2 + 1, np.ceil(n * min(per_grain, n) * 1.2) + 16))

    def copy(self) -> ContactState:
        """Deep copy (same capacity, same live buffer)."""
        c = ContactState.__new__(ContactState)
        c.__dict__.update(self.__dict__)
        for key in ("pair_count", "offsets", "counts", *self.PAIR_ARRAYS):
            setattr(c, key, [wp.clone(a) for a in getattr(self, key)])
        for key in ("w_flags", "w_xi", "w_pt", "wc_force", "wc_torque", "wc_valid", "x_ref", "a_ref"):
            setattr(c, key, wp.clone(getattr(self, key)))
        return c


class SleepState:
    """Which grains sleep (`SolverSettings.sleep_speed` > 0), shared by a state and its twin.

    - ``state``: (n,) int32, `kernels.SLEEP_AWAKE` (0), `SLEEP_NEW` (1: fell asleep last step) or
      `SLEEP_ASLEEP` (2). A sleeping grain has zero velocity and is not integrated.
    - ``still``: (n,) float, s: how long an awake grain has been slower than ``sleep_speed`` and
      in contact.
    - ``wake``: (n,) int32, 1 = an awake grain touching this sleeping one moves faster than
      ``sleep_speed`` (set by the contact kernels, cleared by the integrator every step).
    - ``ref_force``: (n,) vec2, N/m, and ``ref_torque``: (n,) float, N m/m: the contact force and
      torque on the grain in its first step asleep (the load it sleeps under).

    Allocated for every model (n small arrays); only kernels of sleeping scenes touch them.
    ``arrays`` is the kernels' `Sleep` struct over the same arrays.
    """

    def __init__(self, model) -> None:
        n = model.n_grains
        dev, F, V2 = model.device, model.k.F, model.k.V2
        self.state = wp.zeros(n, dtype=wp.int32, device=dev)
        self.still = wp.zeros(n, dtype=F, device=dev)
        self.wake = wp.zeros(n, dtype=wp.int32, device=dev)
        self.ref_force = wp.zeros(n, dtype=V2, device=dev)
        self.ref_torque = wp.zeros(n, dtype=F, device=dev)
        self.model = model
        self._pack()

    def _pack(self) -> None:
        a = self.model.k.Sleep()
        a.state = self.state
        a.still = self.still
        a.wake = self.wake
        a.ref_force = self.ref_force
        a.ref_torque = self.ref_torque
        self.arrays = a

    def copy(self) -> SleepState:
        """Deep copy."""
        c = SleepState.__new__(SleepState)
        c.model = self.model
        for key in ("state", "still", "wake", "ref_force", "ref_torque"):
            setattr(c, key, wp.clone(getattr(self, key)))
        c._pack()
        return c

    def wake_all(self) -> None:
        """Wake every grain (e.g. after writing poses or velocities directly)."""
        for a in (self.state, self.still, self.wake):
            a.zero_()


class State:
    """Time-varying part of a simulation (n grains), arrays on the model's device and dtype.

    - ``positions``: (n,) vec2d (always float64), m, centroid positions.
    - ``angles``: (n,) float64 (always), rad, rotation of each grain from its type's local frame.
    - ``velocities``: (n,) vec2, m/s, centroid velocities.
    - ``omegas``: (n,) float, rad/s, angular velocities (counter-clockwise positive).
    - ``rotations``: (n,) vec2, (cos, sin) of ``angles``; derived, kept in sync by the solver
      (call :meth:`sync_rotations` after writing ``angles`` directly).
    - ``contacts``: `ContactState` (neighbour list and tangential history), shared with the twin
      state a solver alternates with.
    - ``sleep``: `SleepState` (which grains sleep; per-grain arrays, see there), shared likewise.
      Call ``state.sleep.wake_all()`` after writing poses or velocities of sleeping grains.
    - ``time``: float, s, simulated time; ``steps``: int, steps taken (host-side bookkeeping).
    - ``rest_clock``: float, s, how long the packing has met the rest rule without a break (-1:
      not now), carried from one `Solver.run` to the next so that a run continues where the last
      one stopped.
    """

    def __init__(
        self,
        model,
        positions: wp.array,
        angles: wp.array,
        velocities: wp.array,
        omegas: wp.array,
        contacts: ContactState | None = None,
        rotations: wp.array | None = None,
        sleep: SleepState | None = None,
    ) -> None:
        self.model = model
        self.positions = positions
        self.angles = angles
        self.velocities = velocities
        self.omegas = omegas
        if rotations is None:
            rotations = wp.empty(angles.shape[0], dtype=model.k.V2, device=model.device)
            wp.launch(model.k.rotations, dim=angles.shape[0], inputs=[angles, rotations], device=model.device)
        self.rotations = rotations
        self.contacts = contacts if contacts is not None else ContactState(model)
        self.sleep = sleep if sleep is not None else SleepState(model)
        self.time = 0.0
        self.steps = 0
        self.rest_clock = -1.0

    @classmethod
    def from_numpy(cls, model, positions, angles=None, velocities=None, omegas=None) -> State:
        """Build from numpy-like arrays: positions (n, 2) m, angles (n,) rad, velocities (n, 2)
        m/s, omegas (n,) rad/s; missing ones are zero."""
        n = model.n_grains
        f = model.np_float

        def arr(a, shape, name, dtype=f):
            if a is None:
                return np.zeros(shape, dtype=dtype)
            a = np.asarray(a, dtype=np.float64)
            if a.shape != shape:
                raise UserError(f"{name} must have shape {shape}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise UserError(f"{name} contains NaN or infinite values")
            return a.astype(dtype)

        dev, F, V2 = model.device, model.k.F, model.k.V2
        # poses are float64 whatever the model's dtype: 1e-4 m overlaps (k = 1e11) must be
        # resolved 100 m from the origin, where float32 steps by 8e-6 m
        return cls(
            model,
            wp.array(arr(positions, (n, 2), "positions", np.float64), dtype=wp.vec2d, device=dev),
            wp.array(arr(angles, (n,), "angles", np.float64), dtype=wp.float64, device=dev),
            wp.array(arr(velocities, (n, 2), "velocities"), dtype=V2, device=dev),
            wp.array(arr(omegas, (n,), "omegas"), dtype=F, device=dev),
        )

    def twin(self) -> State:
        """A second state with its own pose/velocity arrays sharing this state's contacts
        (what a solver writes the next step into)."""
        dev = self.model.device
        t = State(
            self.model,
            wp.empty_like(self.positions, device=dev),
            wp.empty_like(self.angles, device=dev),
            wp.empty_like(self.velocities, device=dev),
            wp.empty_like(self.omegas, device=dev),
            self.contacts,
            wp.empty_like(self.rotations, device=dev),
            self.sleep,
        )
        return t

    def sync_rotations(self) -> None:
        """Recompute ``rotations`` from ``angles``."""
        m = self.model
        wp.launch(
            m.k.rotations, dim=self.angles.shape[0], inputs=[self.angles, self.rotations], device=m.device
        )

    def copy(self) -> State:
        """Deep copy, including the contact history."""
        s = State(
            self.model,
            wp.clone(self.positions),
            wp.clone(self.angles),
            wp.clone(self.velocities),
            wp.clone(self.omegas),
            self.contacts.copy(),
            wp.clone(self.rotations),
            self.sleep.copy(),
        )
        s.time = self.time
        s.steps = self.steps
        s.rest_clock = self.rest_clock
        return s

    def assign(self, other: State) -> None:
        """Copy poses and velocities of ``other`` into this state's arrays (same model)."""
        wp.copy(self.positions, other.positions)
        wp.copy(self.angles, other.angles)
        wp.copy(self.velocities, other.velocities)
        wp.copy(self.omegas, other.omegas)
        wp.copy(self.rotations, other.rotations)
        self.contacts = other.contacts
        self.sleep = other.sleep
        self.time = other.time
        self.steps = other.steps
        self.rest_clock = other.rest_clock

    def sleeping(self) -> np.ndarray:
        """(n,) bool: which grains sleep now (all False unless the solver settings let grains sleep)."""
        return self.sleep.state.numpy() != kn.SLEEP_AWAKE

    def numpy(self) -> dict[str, np.ndarray]:
        """float64 numpy copies: positions (n, 2) m, angles (n,) rad, velocities (n, 2) m/s,
        omegas (n,) rad/s."""
        return {
            "positions": self.positions.numpy().astype(np.float64).reshape(-1, 2),
            "angles": self.angles.numpy().astype(np.float64),
            "velocities": self.velocities.numpy().astype(np.float64).reshape(-1, 2),
            "omegas": self.omegas.numpy().astype(np.float64),
        }
