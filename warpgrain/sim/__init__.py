"""LS-DEM engine: rigid 2D grains with boundary nodes and level sets, in NVIDIA Warp.

Public API (other modules code against this; extend, don't break)::

    from warpgrain.sim import (Model, State, Solver, SimulationUnstable, Material, SolverSettings,
                               Preset, Box, HalfPlane, get_preset, RunReport)
    from warpgrain.sim.scenes import pluviation

    preset = get_preset("paper")          # Preset(name, material, solver); unknown name -> UserError
    preset = preset.replace(mu=0.0, rest_speed=0.02)   # variants: fields of either part by name
    preset.material: Material; preset.solver: SolverSettings   # frozen, validated; as_dict() flat
    model, state = pluviation(shapes, n, box=Box(108.0, 402.0), seed=0, params=preset,
                              device="cpu", dtype="float32", counts=None)
    solver = Solver(model, dt=None, settings=None)   # dt=None: automatic stable dt (solver.dt, s);
        # settings=None: the preset's (model.preset.solver); solver.settings: SolverSettings
    report = solver.run(state, t_max=60.0, max_steps=None, until_rest=True,
                        callback=None, callback_every=1000)
        # advances `state` in place; stops at rest, after t_max s of simulated time (of this
        # run) or max_steps; callback(state, step, t) every callback_every steps of dt (step:
        # steps of dt in this run, t = state.time); raises SimulationUnstable on blow-up
    report: RunReport(steps, sim_time_s, wall_s, at_rest, stop_reason, dt, steps_per_s,
                      node_checks, node_checks_per_s, ls_samples, contacts, contact_patches,
                      pair_rebuilds, max_speed, kinetic_energy, substeps, max_substep_level,
                      skipped, sleeping);
                      report.as_dict()
    solver.steps_per_s, solver.node_checks_per_s     # of the last run
    solver.max_node_move   # m: most a boundary point moves per step (max_node_step * h_min)
    snap = state.numpy()   # {"positions": (n,2) m, "angles": (n,) rad, "velocities": (n,2) m/s,
                           #  "omegas": (n,) rad/s}, float64 copies (safe to keep)
    pairs = solver.contact_pairs(state)   # (m, 2) int64: grain pairs i<j whose shapes overlap now
    force, torque = solver.contact_forces(state)   # (n, 2) N/m, (n,) N m/m of the contacts now
    solver.energy(state)   # {"kinetic", "potential", "elastic", "total"} J per m depth
    solver.elastic_energy(state)   # J per m depth, the normal springs' now
    solver.contact_tolerance   # m: how far the engine's contact geometry can be from the polygons'
    phi, grad = model.phi(type_index, points)   # the narrowphase's distance field of a grain type
    solver.step(state_in, state_out, dt=None)   # one step; the only thing that advances time
    model.grain_types: list[Grain]; model.type_of_grain: (n,) int32; model.box: Box | None;
    model.walls: list[HalfPlane]; model.n_grains; model.material: Material (the physics);
    model.preset: Preset (what it was built from; Solver(model)'s default settings); model.masses,
    model.inertias, model.radii: (n,) float64 (kg, kg m^2 per m depth; m)
    state = model.state(positions, angles=None, velocities=None, omegas=None); state.copy();
    state.time (s), state.steps, state.rest_clock (s the rest rule has held; carried across runs)

Physics on the model, numerics on the solver, as in NVIDIA Newton (`warpgrain.sim.presets` says
why each field is where it is). `Material` fields (the physics, ``model.material``): density
kg/m^3; k_n, k_s kg/s^2 (N/m per m depth); mu; e_n, e_s; gravity m/s^2; global_damping 1/s;
damping_speed m/s. `SolverSettings` fields (the numerics, ``solver.settings``): dt_factor;
rest_speed m/s; rest_time s; rest_fraction; check_every steps; overlap_tol, energy_tol (blow-up);
skin (bounding radii); max_node_step (speed limit of a step, in level-set cells: see "Time step"
below); sleep_speed m/s, sleep_time s, sleep_force (sleeping grains, off by default: see below).
`Preset`: name, material, solver. Presets "paper" (Table 3) and "fast" (provisional, see
presets.py); `get_preset(name)`; `PRESETS`.

Other scenes (`warpgrain.sim.scenes`): ``scene`` (anything), ``drop``, ``incline``,
``disk_grain``, ``rectangle_grain``, ``c_grain``.

Method (the paper's Sect. 3; Kawamoto et al. 2016). Each grain is rigid (x, y, angle; v, omega)
and carries its type's boundary nodes; each type has one signed-distance level set (negative
inside). Broadphase: a cell grid on bounding circles (counting sort), with a skin so the pair list
is rebuilt only every few tens of steps. Narrowphase: the nodes of grain a are sampled in grain
b's level set by bilinear interpolation, and the other way round; only a pair's candidate nodes are
scanned (listed with the pair: the node ranges that can come within the contact band of b's surface
while neither grain moves or turns by more than the skin, |dx| + |dtheta| r, by the skin and the
level set's slope; checked per pair, and past it the pair scans every node chunk that meets b's
bounding circle), and nodes outside b's bounding circle are skipped first; the result is the same,
bit for bit, as scanning every node.

What the narrowphase sees is the polygon (issue 13). The bilinear grid errs by ~h^2 / (8 r) on a
surface of radius of curvature r (4e-4 m for the area-6 m^2 disk at h = d/40), more than the static
overlaps of a packing at k_n = 1e11 (1e-6 to 1e-4 m), so it only *screens*: a node whose bilinear
value is within its candidate band (h_node / 8) plus the grid's error bound of the surface gets
the exact signed distance to the other grain's polygon and its exact normal, from a short list of
candidate edges per grid cell (`warpgrain.shape.surface`; `Model.phi` evaluates the same field).
And a light contact's lens (~2 sqrt(2 R delta) wide: 7 mm at 1e-5 m) falls between nodes 87 mm
apart: so each patch also gets its deepest point *between* nodes, the maximum of the quartic through
the penetrations of its five nodes nearest the contact, with the Lagrange-interpolated normal,
position and lever arm (envelope theorem), added to the patch as one more node of 10x its boundary
share (`kernels.pt_refine`); nodes within the candidate band but not yet inside start a patch, so a
contact between nodes is seen. Where the penetration is not smooth (a corner of either grain: its
second differences vanish beside the kink) or flat, the nodes stand as before. The contact potential
is continuous (a jump pumps energy into a grain rocking across it, and the pile never rests): the
candidate band is tested on the exact distance, a patch is split where penetrating nodes follow
more than `kernels.GAP` that are not, and the refined point's weight ramps to zero at each of its
tests (smoothness, `kernels.GAIN_MAX`, a second hump of the patch as deep: `kernels.FAR`);
tests/test_sim_continuity.py. Measured: two area-6
disks (4096-gon) pressed together by 1e-5 m push with k_n times the polygons' overlap to within
`Solver.contact_tolerance`; a frictionless head-on pair at random orientations is deflected and
spun by < 0.1 % of the impact speed (it was up to 5-6 %); tests/test_sim_fidelity.py.
`Solver.contact_tolerance` (= `Model.contact_tolerance`): the engine follows a smooth curve through
the nodes on the polygons, which strays from the polygon facets by their sagitta (2 x, one per
grain; 1.3e-5 m for the default 720-gon disk), plus the quartic's error and float rounding; a
geometric contact count with this gap tolerance sees every contact the engine makes.

Contact law (Table 3 of the paper, linear spring-dashpot) and how forces scale with node count.
DECISION: a contact's stiffness does not grow with the number of nodes in contact. Penetrating
nodes that are consecutive along a boundary (gaps of <= 2 nodes) form a contact *patch*; the
patches of both grains that describe the same contact are merged into one. Each patch is one
linear spring in its depth

    delta_q = sum_k w_k d_k^(Q+1) / sum_k w_k d_k^Q        (Q = 12, w_k = boundary share)

the order-Q Lehmer mean of the node penetrations d_k: the deepest penetration for a curved
contact or a corner (to within ~3 % when many nodes resolve it), the mean for a flat face pressed
evenly. The normal force is -grad(k_n delta_q^2 / 2): each node pushes along its level-set
gradient with its share of d(delta_q)/d(d_k), so the law is conservative (flat faces resting on
flat faces get a proper, smooth rotational stiffness; no flutter), and with one node in contact it
is exactly the paper's per-node spring k_n d. The dashpot acts on d(delta_q)/dt with
c_n = 2 zeta_n sqrt(m_eff k_n) / (delta_q / d_max), zeta = -ln e / sqrt(pi^2 + ln^2 e),
m_eff = m_a m_b / (m_a + m_b) (m_a against a wall). The normal force is not clipped at zero, so
a contact is exactly the linear spring-dashpot whose restitution is e_n and whose duration is
pi / (omega_0 sqrt(1 - zeta^2)) (a few % longer when many nodes share a curved contact).

Tangential: a spring xi along the tangent with history (carried from step to step by matching
patches by their contact point, the d^Q-weighted mean node position, in the first grain's body
frame; up to 8 patches per pair, e.g. non-convex grains touching at several places; kept through
neighbour-list rebuilds), F_t = -k_s xi - c_s v_t, c_s from e_s as c_n from e_n, capped by
Coulomb at mu times the *elastic* normal force k_n delta_q |grad delta_q|: the dashpot's impulse
over a contact integrates to zero, so in gross sliding the tangential impulse is exactly mu times
the normal impulse. When sliding, xi is reset so spring plus dashpot equal the cap. The slip
velocity v_t and the friction force are taken at the patch's deepest node, a material point of
the surface (a disk rolling on its nodes has no slip there).

Why not the alternatives: the paper's per-node forces make the contact stiffness proportional to
the number of nodes in contact, which grows with node density, overlap and orientation, so
restitution and contact time depend on node count and impact speed; weighting by boundary share
(Feldfogel et al. 2023) converges under refinement but turns the linear spring into a
~delta^(3/2) law on curved surfaces and ~delta^2 at corners, so e_n is no longer the restitution
set; a plain deepest-node spring applied at the patch centre is node-count independent but not
conservative, and a block resting on a face flutters. tests/test_sim_contact.py checks
restitution and friction at 1x, 2x and 4x nodes (within 5 %).

Walls: the paper's box (floor y = 0, sides x = 0 and x = width, open top) and any half-plane
(`HalfPlane`, e.g. `HalfPlane.incline(theta)`), with the same law. Gravity -y. Integrator:
symplectic (semi-implicit) Euler, with a global damping of touching grains
(`Material.global_damping`, 1/s in both presets, 0 turns it off) so that piles come to rest.
Time step (automatic: dt_factor * sqrt(m_crit / k)), stopping rules (at rest, `solver.quiet`: every
grain but max(1, floor(`SolverSettings.rest_fraction` n)) rattlers slower than
`SolverSettings.rest_speed`, and
the rms speed sqrt(2 KE / M) too, for `SolverSettings.rest_time`; the clock lives on the state, so a
run continued by another call goes on counting) and blow-up detection (its energy reference is the
start's total energy, elastic included, so a run may start mid-collision): see
`warpgrain.sim.solver`. Accuracy of the time step: the restitution of a contact
resolved in n steps is off by ~1/n and an elastic collision's energy by ~(pi/n)^2 (dt_factor
0.2 gives n >= 15; verification tests use finer steps). Speed limit: `Solver.run` never lets a
boundary point move more than ``Solver.max_node_move`` = `SolverSettings.max_node_step` (1.0) times the
smallest level-set spacing h of the grain types in one step (predicted as for the neighbour
list: up to (2 v_max + g tau) per unit time in a chunk of duration tau, since two grains may
close at twice the fastest speed); where a step of dt would, that stretch runs as sub-steps
dt / 2^m with the smallest such m (<= 10, else SimulationUnstable), every kernel (forces,
tangential spring history, damping, integration) using the sub-step. So a 100 m/s grain cannot
jump through a level set or a thin grain (tests/test_sim_stress.py). t_max stays exact;
``State.steps``/``RunReport.steps`` count sub-steps as steps, ``RunReport.substeps`` and
``max_substep_level`` say how many and how fine. For area-6 m^2 grains (h = d_eq / 40) it
engages above ~40 m/s with "fast" (~70 m/s at dt_factor 0.3) and ~1000 m/s with "paper";
a run that never needs it is bit-identical to one without it.

Precision: float32 arithmetic by default (float64 selectable with dtype="float64"), but absolute
positions and angles are always float64 (`State.positions` is vec2d): a k_n = 1e11 overlap of
1e-4 m must be resolved 100 m from the origin, where float32 positions step by 8e-6 m and the
packing never comes to rest. Kernels work on relative positions.

Specialisation: kernels are generated per float type, friction (mu = 0 scenes compile without
tangential history and allocate none), number of grain types and sleep (below); scenes without
walls never launch the wall kernel. benchmarks/bench_skip.py measures what each saves (results
unchanged, bit for bit; ``Model(..., specialise=...)`` is its hook to force the general kernels).
Device "cpu" by default, "cuda" runs the same code (steps are replayed as CUDA graphs there, as
CPU graphs on "cpu").

Sleeping grains (opt-in: `SolverSettings.sleep_speed` > 0; off in both presets). A grain whose fastest
boundary point stays slower than ``sleep_speed`` while touching something for ``sleep_time``
sleeps: its velocity is zeroed and it is not integrated. A pair of sleeping grains is evaluated
once with both at rest (v = 0: the static force, no dashpot) and then skipped (no narrowphase;
its cached force is added), as are a sleeping grain's walls; `RunReport.skipped` counts the
skipped evaluations, `RunReport.sleeping` and `State.sleeping()` say who sleeps. A sleeper wakes
(and is integrated in that same step, with its complete force) when an awake grain touching it
moves faster than ``sleep_speed``, or when the contact force or torque on it (live pairs with
awake grains plus the cached ones) differs from the load it fell asleep under by more than
``sleep_force`` (fraction of gravity, as an acceleration of its fastest boundary point). The
approximation: a grain slower than sleep_speed is stopped (kinetic energy < m sleep_speed^2 / 2
removed once), and a sleeper holds still against load changes below sleep_force m g, which would
have moved it by ~ sleep_force m g / k_n (1.6e-5 m at k_n = 1e9 for a 6 m^2 grain); the wake
rule is cumulative (against the load at sleep, not the last step), so slow loading wakes it too.
"""

from warpgrain.sim.model import Box, HalfPlane, Model
from warpgrain.sim.presets import PRESETS, Material, Preset, SolverSettings, get_preset
from warpgrain.sim.solver import RunReport, SimulationUnstable, Solver
from warpgrain.sim.state import ContactState, State

__all__ = [
    "PRESETS",
    "Box",
    "ContactState",
    "HalfPlane",
    "Material",
    "Model",
    "Preset",
    "RunReport",
    "SimulationUnstable",
    "Solver",
    "SolverSettings",
    "State",
    "get_preset",
]
