"""Compiled inner loops of the shape descriptors and validity checks: NVIDIA Warp kernels run on
the CPU.

The genetic algorithm costs a population (about 30 new curves of 500 points) every generation, and
that is its whole budget. In numpy the cost of a curve was mostly paid per operation (temporaries,
gathers, one call per step of every search), so the per-curve work lives here, one serial CPU
thread per curve (Warp runs CPU kernels on one thread, so the GA's one-process-per-core
parallelism is unaffected):

- `spline_fit`: the periodic chord-length cubic spline (a cyclic tridiagonal solve per curve);
- `spline_sample`: points at uniform chord-length parameter on it (`batch_spline`);
- `analyse`: per curve, uniform arc-length resampling, the self-intersection test, the convex hull
  (Melkman's linear algorithm where the curve is simple) and the whole inscribed-circle search;
- `hull_area`, `bottleneck`, `self_intersects`: the general-purpose kernels.

The Fourier smoothing, curvature and corner counts stay in numpy (`warpgrain.shape.descriptors`),
which does them in a few calls per batch. Imported lazily by `warpgrain.shape.descriptors` and
`warpgrain.shape.validity`.
"""

from __future__ import annotations

import collections
import functools
import threading
from collections.abc import Callable

import numpy as np
import warp as wp

wp.config.quiet = True
# Nothing here is differentiated: no adjoint code (it would double what the compiler has to build).
wp.set_module_options({"enable_backward": False})
if hasattr(wp, "LOG_WARNING"):
    wp.config.log_level = wp.LOG_WARNING  # Warp >= 1.12: no "initialized" / "module loaded" chatter
_DEVICE = "cpu"
_ready = False


def _init() -> None:
    """Initialise Warp once, without the native CUDA-driver notice a machine without a GPU prints
    (it would land in the stderr of every `warpgrain describe`); anything else Warp prints while
    starting, and every Python error, still reaches the user (`warpgrain.warp_runtime`)."""
    global _ready
    if _ready:
        return
    from warpgrain.warp_runtime import init_warp

    init_warp("cpu")  # these kernels always run on the CPU (_DEVICE)
    _ready = True


def _vec2(a: np.ndarray) -> wp.array:
    # The kernels only read their inputs, so a contiguous numpy array is shared, not copied.
    return wp.array(np.ascontiguousarray(a, dtype=np.float64), dtype=wp.vec2d, device=_DEVICE, copy=False)


def _f64(a: np.ndarray) -> wp.array:
    return wp.array(np.ascontiguousarray(a, dtype=np.float64), dtype=wp.float64, device=_DEVICE, copy=False)


def _zeros(shape: tuple[int, ...], dtype: type) -> wp.array:
    return wp.zeros(shape, dtype=dtype, device=_DEVICE)


SQUARED_LOW = 1.0 - 2.0**-40
SQUARED_HIGH = 1.0 + 2.0**-40
"""A length compared with a limit via squares decides only outside limit * [SQUARED_LOW,
SQUARED_HIGH]: far beyond the few roundings between |v|^2, its square root and the limit."""


_local = threading.local()


class _Prepared:
    """A recorded kernel launch with its input, scratch and output arrays, kept between calls.

    The GA launches the same kernels on batches of about the same size every generation; making
    the arrays, wrapping numpy inputs and packing some 40 arguments each time cost more than many
    of the kernels themselves. Arrays have room for ``capacity`` curves (a power of two), so that
    one set serves batches of any size up to it; per call the inputs are copied into the first rows
    of their arrays and the launch size is set. Kept per thread (`threading.local`), so that threads
    never share buffers."""

    def __init__(self, kernel: wp.Kernel, capacity: int, args: list, outputs: dict[str, wp.array]) -> None:
        self.capacity = capacity
        self.cmd = wp.launch(kernel, dim=capacity, inputs=args, outputs=list(outputs.values()),
                             device=_DEVICE, record_cmd=True)
        self.views = {i: a.numpy() for i, a in enumerate(args) if isinstance(a, wp.array)}
        self.outputs = {k: a.numpy() for k, a in outputs.items()}

    def run(
        self, n: int, inputs: dict[int, object], want: tuple[str, ...] | None = None
    ) -> dict[str, np.ndarray]:
        """Launch on the first ``n`` rows with the arguments ``inputs`` ({position: value}: arrays
        are copied into the first n rows of the array there, scalars are set); returns copies of
        the first ``n`` rows of the outputs named in ``want`` (default all), since the buffers are
        reused by the next call."""
        for i, v in inputs.items():
            view = self.views.get(i)
            if view is None:
                self.cmd.set_param_at_index(i, v)
            else:
                view[:n] = v
        self.cmd.set_dim(n)
        self.cmd.launch()
        names = self.outputs if want is None else want
        return {k: self.outputs[k][:n].copy() for k in names}


PREPARED_KEPT = 24
"""Prepared launches kept per thread (least recently used dropped): the GA needs about ten, while
`describe` of many polygons makes one spline launch per knot count."""


def _prepared(key: tuple, n: int, make: Callable[[int], _Prepared]) -> _Prepared:
    """The `_Prepared` launch for ``key`` with room for ``n`` rows (made by ``make(capacity)``)."""
    store = _local.__dict__.setdefault("prepared", collections.OrderedDict())
    capacity = max(8, 1 << (int(n) - 1).bit_length())
    item = store.get(key)
    if item is None or item.capacity < n:
        item = store[key] = make(capacity)
        while len(store) > PREPARED_KEPT:
            store.popitem(last=False)
    store.move_to_end(key)
    return item


# ============================================================================ centring
@wp.kernel
def _centre_kernel(
    p: wp.array2d(dtype=wp.vec2d), centred: wp.array2d(dtype=wp.vec2d), mean: wp.array(dtype=wp.vec2d)
):
    # numpy's p.mean(axis=1) of a (B, M, 2) array adds the points in order (a running sum) and
    # divides by M: the same operations here, so p - mean is the same to the bit.
    b = wp.tid()
    m = p.shape[1]
    s = p[b, 0]
    for i in range(1, m):
        s = s + p[b, i]
    c = s / wp.float64(m)
    mean[b] = c
    for i in range(m):
        centred[b, i] = p[b, i] - c


def centre(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``points - points.mean(axis=1, keepdims=True)`` (B, M, 2) and that mean (B, 1, 2)."""
    _init()
    B, M, _ = points.shape

    def make(cap: int) -> _Prepared:
        outs = {"centred": _zeros((cap, M), wp.vec2d), "mean": _zeros((cap,), wp.vec2d)}
        return _Prepared(_centre_kernel, cap, [_zeros((cap, M), wp.vec2d)], outs)

    out = _prepared(("centre", M), B, make).run(B, {0: points})
    return out["centred"], out["mean"][:, None, :]


# ============================================================================ area moments
vec6d = wp.types.vector(length=6, dtype=wp.float64)


@wp.func
def _moment_terms(p: wp.array2d(dtype=wp.vec2d), b: int, i: int) -> vec6d:
    # The six summands of `warpgrain.shape.descriptors._moments` at vertex i, written as there.
    m = p.shape[1]
    i1 = i + 1
    if i1 == m:
        i1 = 0
    x = p[b, i][0]
    y = p[b, i][1]
    xn = p[b, i1][0]
    yn = p[b, i1][1]
    two = wp.float64(2.0)
    cross = x * yn - xn * y
    return vec6d(
        cross,
        (x + xn) * cross,
        (y + yn) * cross,
        (x * x + x * xn + xn * xn) * cross,
        (y * y + y * yn + yn * yn) * cross,
        (x * yn + two * x * y + two * xn * yn + xn * y) * cross,
    )


@wp.kernel
def _moment_sums_kernel(
    p: wp.array2d(dtype=wp.vec2d),
    program: wp.array2d(dtype=wp.int32),
    acc: wp.array2d(dtype=vec6d),
    stack: wp.array2d(dtype=vec6d),
    sums: wp.array(dtype=vec6d),
):
    # numpy's row sums (``a.sum(axis=1)`` of a contiguous row: pairwise summation) of the six
    # summands, in numpy's order: ``program`` lists the blocks (start, length) of its recursion and
    # the additions (-1, 0) in postfix order; a block of 8 <= n <= 128 is summed with 8 running sums
    # combined as ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7)), then its tail; a shorter one
    # from 0 in order.
    b = wp.tid()
    top = int(0)  # noqa: UP018
    for k in range(program.shape[0]):
        lo = program[k, 0]
        n = program[k, 1]
        if lo < 0:
            top -= 1
            stack[b, top - 1] = stack[b, top - 1] + stack[b, top]
        else:
            res = vec6d()
            if n < 8:
                for i in range(n):
                    res = res + _moment_terms(p, b, lo + i)
            else:
                for j in range(8):
                    acc[b, j] = _moment_terms(p, b, lo + j)
                i = int(8)  # noqa: UP018
                while i < n - n % 8:
                    for j in range(8):
                        acc[b, j] = acc[b, j] + _moment_terms(p, b, lo + i + j)
                    i += 8
                res = ((acc[b, 0] + acc[b, 1]) + (acc[b, 2] + acc[b, 3])) + (
                    (acc[b, 4] + acc[b, 5]) + (acc[b, 6] + acc[b, 7]))
                while i < n:
                    res = res + _moment_terms(p, b, lo + i)
                    i += 1
            stack[b, top] = res
            top += 1
    sums[b] = stack[b, 0]


def _pairwise_program(n: int) -> np.ndarray:
    """numpy's pairwise-summation recursion over n elements as (start, length) blocks and (-1, 0)
    additions, in postfix order (blocks of at most 128 are summed directly)."""
    out: list[tuple[int, int]] = []

    def walk(lo: int, k: int) -> None:
        if k <= 128:
            out.append((lo, k))
            return
        k2 = k // 2
        k2 -= k2 % 8
        walk(lo, k2)
        walk(lo + k2, k - k2)
        out.append((-1, 0))

    walk(0, n)
    return np.array(out, dtype=np.int32)


def moment_sums(points: np.ndarray) -> np.ndarray:
    """The six row sums (B, 6) of `warpgrain.shape.descriptors._moments` for closed polygons
    (B, M, 2), to the bit as numpy sums them."""
    _init()
    B, M, _ = points.shape
    program = _pairwise_program(M)

    def make(cap: int) -> _Prepared:
        args = [_zeros((cap, M), wp.vec2d), wp.array(program, dtype=wp.int32, device=_DEVICE),
                _zeros((cap, 8), vec6d), _zeros((cap, len(program)), vec6d)]
        return _Prepared(_moment_sums_kernel, cap, args, {"sums": _zeros((cap,), vec6d)})

    return _prepared(("moments", M), B, make).run(B, {0: points})["sums"]


# ============================================================================ periodic cubic spline
# Every expression below repeats, operation for operation, what numpy (and LAPACK's dgtsv, for the
# tridiagonal solve) computed before these kernels existed, so that the numbers are the same to the
# last bit wherever the order of floating-point operations could be kept (Warp's CPU code does not
# fuse multiply-adds). tests/test_descriptors_fast.py compares them with that reference.
@wp.kernel
def _spline_fit_kernel(
    p: wp.array2d(dtype=wp.vec2d),
    delta: wp.array2d(dtype=wp.vec2d),
    h: wp.array2d(dtype=wp.float64),
    d: wp.array2d(dtype=wp.float64),
    x: wp.array2d(dtype=wp.vec3d),
    m: wp.array2d(dtype=wp.vec2d),
    c1: wp.array2d(dtype=wp.vec2d),
    c2: wp.array2d(dtype=wp.vec2d),
    c3: wp.array2d(dtype=wp.vec2d),
    info: wp.array(dtype=wp.int32),
):
    # The cyclic tridiagonal system of the periodic C2 spline (second derivatives m at the knots)
    # with the two corner entries moved into a Sherman-Morrison correction: Gaussian elimination
    # without pivoting (the matrix is diagonally dominant, so dgtsv never pivots either) on the
    # right-hand sides (x, y, u) at once, then m = y - z (v_y / (1 + v_z)).
    b = wp.tid()
    k_n = p.shape[1]
    two = wp.float64(2.0)
    six = wp.float64(6.0)
    hl = h[b, k_n - 1]
    sl = delta[b, k_n - 1] / hl
    for i in range(k_n):
        hi = h[b, i]
        s = delta[b, i] / hi
        r = six * (s - sl)
        d[b, i] = two * (hl + hi)
        x[b, i] = wp.vec3d(r[0], r[1], wp.float64(0.0))
        hl = hi
        sl = s
    corner = h[b, k_n - 1]
    gamma = -d[b, 0]
    d[b, 0] = d[b, 0] - gamma
    d[b, k_n - 1] = d[b, k_n - 1] - corner * corner / gamma
    x0 = x[b, 0]
    x[b, 0] = wp.vec3d(x0[0], x0[1], gamma)
    xl = x[b, k_n - 1]
    x[b, k_n - 1] = wp.vec3d(xl[0], xl[1], corner)
    bad = int(0)  # noqa: UP018 (Warp: a typed, mutable variable)
    for i in range(k_n - 1):
        di = d[b, i]
        off = h[b, i]
        if not (wp.abs(di) >= wp.abs(off)) or di == wp.float64(0.0):
            bad = 1
        fact = off / di
        d[b, i + 1] = d[b, i + 1] - fact * off
        x[b, i + 1] = x[b, i + 1] - fact * x[b, i]
    if d[b, k_n - 1] == wp.float64(0.0):
        bad = 1
    x[b, k_n - 1] = x[b, k_n - 1] / d[b, k_n - 1]
    for j in range(k_n - 1):
        i = k_n - 2 - j
        x[b, i] = (x[b, i] - h[b, i] * x[b, i + 1]) / d[b, i]
    ratio = corner / gamma
    y0 = x[b, 0]
    yl = x[b, k_n - 1]
    vy = wp.vec2d(y0[0], y0[1]) + ratio * wp.vec2d(yl[0], yl[1])
    vz = y0[2] + ratio * yl[2]
    w = vy / (wp.float64(1.0) + vz)
    for i in range(k_n):
        xi = x[b, i]
        m[b, i] = wp.vec2d(xi[0], xi[1]) - xi[2] * w
    for i in range(k_n):
        i1 = i + 1
        if i1 == k_n:
            i1 = 0
        hh = h[b, i]
        mi = m[b, i]
        mn = m[b, i1]
        c1[b, i] = delta[b, i] / hh - hh * (two * mi + mn) / six
        c2[b, i] = wp.float64(0.5) * mi
        c3[b, i] = (mn - mi) / (six * hh)
    info[b] = bad


def spline_fit(
    points: np.ndarray, delta: np.ndarray, h: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The periodic chord-length cubic splines through closed curves ``points`` (B, K, 2), given
    their chords ``delta`` (B, K, 2) (p_{i+1} - p_i) and chord lengths ``h`` (B, K) (> 0).

    Returns the segment coefficients c1, c2, c3 (B, K, 2)
    (segment i is p_i + c1 u + c2 u^2 + c3 u^3, u in [0, h_i]; c1 is the first derivative at the
    knot) and a (B,) bool that is True where the system could not be solved without pivoting (a
    zero or non-finite pivot: only for degenerate input)."""
    _init()
    B, K, _ = points.shape

    def make(cap: int) -> _Prepared:
        vec = lambda: wp.zeros((cap, K), dtype=wp.vec2d, device=_DEVICE)  # noqa: E731
        outs = {"m": vec(), "c1": vec(), "c2": vec(), "c3": vec(), "bad": _zeros((cap,), wp.int32)}
        args = [vec(), vec(), _zeros((cap, K), wp.float64), _zeros((cap, K), wp.float64),
                _zeros((cap, K), wp.vec3d)]
        return _Prepared(_spline_fit_kernel, cap, args, outs)

    out = _prepared(("fit", K), B, make).run(B, {0: points, 1: delta, 2: h}, ("c1", "c2", "c3", "bad"))
    return out["c1"], out["c2"], out["c3"], out["bad"].astype(bool)


@wp.func
def _position(
    p: wp.array2d(dtype=wp.vec2d),
    h: wp.array2d(dtype=wp.float64),
    c1: wp.array2d(dtype=wp.vec2d),
    c2: wp.array2d(dtype=wp.vec2d),
    c3: wp.array2d(dtype=wp.vec2d),
    b: int,
    k: int,
    u: wp.float64,
) -> wp.vec2d:
    return p[b, k] + u * (c1[b, k] + u * (c2[b, k] + u * c3[b, k]))


@wp.kernel
def _spline_sample_kernel(
    p: wp.array2d(dtype=wp.vec2d),
    h: wp.array2d(dtype=wp.float64),
    c1: wp.array2d(dtype=wp.vec2d),
    c2: wp.array2d(dtype=wp.vec2d),
    c3: wp.array2d(dtype=wp.vec2d),
    step: wp.array(dtype=wp.float64),
    out: wp.array2d(dtype=wp.vec2d),
):
    # Samples s_i = i * step of the chord-length parameter; the segment is the last knot t_k <= s
    # (knots t_k: running sum of the chords), found by walking since s grows with i.
    b = wp.tid()
    k_n = p.shape[1]
    seg = int(0)  # noqa: UP018
    t_seg = wp.float64(0.0)
    t_next = h[b, 0]
    for i in range(out.shape[1]):
        s = wp.float64(i) * step[b]
        while seg + 1 < k_n and t_next <= s:
            seg += 1
            t_seg = t_next
            t_next = t_next + h[b, seg]
        out[b, i] = _position(p, h, c1, c2, c3, b, seg, s - t_seg)


def spline_sample(
    points: np.ndarray, h: np.ndarray, c1: np.ndarray, c2: np.ndarray, c3: np.ndarray, step: np.ndarray,
    n: int,
) -> np.ndarray:
    """``n`` points (B, n, 2) of the splines of `spline_fit`, at chord-length parameters
    0, step, 2 step, ... (``step`` (B,))."""
    _init()
    B, K, _ = points.shape
    n = int(n)

    def make(cap: int) -> _Prepared:
        args = [_zeros((cap, K), wp.vec2d), _zeros((cap, K), wp.float64)] + [
            _zeros((cap, K), wp.vec2d) for _ in range(3)] + [_zeros((cap,), wp.float64)]
        return _Prepared(_spline_sample_kernel, cap, args, {"out": _zeros((cap, n), wp.vec2d)})

    inputs = {0: points, 1: h, 2: c1, 3: c2, 4: c3, 5: step}
    return _prepared(("sample", K, n), B, make).run(B, inputs)["out"]


# ============================================================================ descriptor geometry
@wp.func
def _wrap(k: int, m: int) -> int:
    # k modulo m in [0, m) (Python's %, which numpy's integer % follows); no division when k is
    # already in range, as it nearly always is.
    out = k
    if k < 0 or k >= m:
        out = k % m
        if out < 0:
            out += m
    return out


@wp.func
def _point_at(
    p: wp.array2d(dtype=wp.vec2d),
    h: wp.array2d(dtype=wp.float64),
    c1: wp.array2d(dtype=wp.vec2d),
    c2: wp.array2d(dtype=wp.vec2d),
    c3: wp.array2d(dtype=wp.vec2d),
    b: int,
    s: wp.float64,
) -> wp.vec2d:
    # The spline at fractional sample index s (index k + f is the parameter t_k + f h_k).
    kf = wp.floor(s)
    k = _wrap(int(kf), p.shape[1])
    return _position(p, h, c1, c2, c3, b, k, (s - kf) * h[b, k])


@wp.func
def _frame_at(
    p: wp.array2d(dtype=wp.vec2d),
    h: wp.array2d(dtype=wp.float64),
    c1: wp.array2d(dtype=wp.vec2d),
    c2: wp.array2d(dtype=wp.vec2d),
    c3: wp.array2d(dtype=wp.vec2d),
    b: int,
    s: wp.float64,
    orient: wp.float64,
):
    # Point and inward unit normal at fractional sample index s (orient: +1 counter-clockwise).
    kf = wp.floor(s)
    k = _wrap(int(kf), p.shape[1])
    u = (s - kf) * h[b, k]
    a1 = c1[b, k]
    a2 = c2[b, k]
    a3 = c3[b, k]
    pos = p[b, k] + u * (a1 + u * (a2 + u * a3))
    d1 = a1 + u * (wp.float64(2.0) * a2 + wp.float64(3.0) * u * a3)
    t = d1 / wp.sqrt(d1[0] * d1[0] + d1[1] * d1[1])
    return pos, orient * wp.vec2d(-t[1], t[0])


@wp.func
def _ball(pt: wp.vec2d, nn: wp.vec2d, q: wp.vec2d, t: wp.float64) -> wp.float64:
    # Curvature (2 n.d - t) / (|d|^2 + t^2) of the circle tangent at pt (inward normal nn) through
    # q, d = q - pt: the inverse shrinking-ball radius; t, a round-off length, keeps the tangent
    # point itself (0/0) from counting.
    d = q - pt
    return (wp.float64(2.0) * wp.dot(nn, d) - t) / (wp.dot(d, d) + t * t)


@wp.func
def _ball_groups(
    p: wp.array2d(dtype=wp.vec2d), b: int, sj: int, n_j: int, size: int, groups: wp.array2d(dtype=wp.vec3d)
):
    # Bounding circle (x, y, radius) of each run of ``size`` consecutive constraint points j * sj
    # (box centre; radius slightly inflated, so that it bounds its points whatever the rounding).
    for g in range((n_j + size - 1) // size):
        j0 = g * size
        j1 = wp.min(j0 + size, n_j)
        q = p[b, j0 * sj]
        lo = q
        hi = q
        for j in range(j0 + 1, j1):
            q = p[b, j * sj]
            lo = wp.vec2d(wp.min(lo[0], q[0]), wp.min(lo[1], q[1]))
            hi = wp.vec2d(wp.max(hi[0], q[0]), wp.max(hi[1], q[1]))
        c = wp.float64(0.5) * (lo + hi)
        r2 = wp.float64(0.0)
        for j in range(j0, j1):
            d = p[b, j * sj] - c
            r2 = wp.max(r2, wp.dot(d, d))
        groups[b, g] = wp.vec3d(c[0], c[1], wp.sqrt(r2) * wp.float64(1.0 + 1.0e-9))


@wp.func
def _ball_max_strided(
    p: wp.array2d(dtype=wp.vec2d),
    b: int,
    pt: wp.vec2d,
    nn: wp.vec2d,
    t: wp.float64,
    sj: int,
    n_j: int,
    groups: wp.array2d(dtype=wp.vec3d),
    size: int,
    hint: int,
    span: wp.float64,
):
    # max over j < n_j of the ball curvature against point j * sj, and the first j that attains it.
    # A point beats the best ball so far only if it lies inside that ball (centre pt + nn / best,
    # radius 1 / best), so a run of points whose bounding circle (`_ball_groups`) misses the ball by
    # a margin (1e-7 of the curve's ``span`` and 1e-12 of the radius: its curvatures are then below
    # the best by far more than any rounding) is skipped. The run holding ``hint`` (the previous
    # tangent point's binding point) goes first, so the best ball is nearly final from the start;
    # ties go to the smaller j, as in a plain first-to-last scan.
    best = wp.float64(-1.0e300)
    arg = int(0)  # noqa: UP018
    hg = hint // size
    for j in range(hg * size, wp.min(hg * size + size, n_j)):
        k = _ball(pt, nn, p[b, j * sj], t)
        if k > best:
            best = k
            arg = j
    for g in range((n_j + size - 1) // size):
        if g != hg:
            visit = True
            if best > wp.float64(0.0):
                radius = wp.float64(1.0) / best
                gc = groups[b, g]
                dx = gc[0] - (pt[0] + radius * nn[0])
                dy = gc[1] - (pt[1] + radius * nn[1])
                reach = radius + gc[2] + wp.float64(1.0e-7) * span + wp.float64(1.0e-12) * radius
                visit = dx * dx + dy * dy < reach * reach
            if visit:
                for j in range(g * size, wp.min(g * size + size, n_j)):
                    k = _ball(pt, nn, p[b, j * sj], t)
                    if k > best or (k == best and j < arg):
                        best = k
                        arg = j
    return best, arg


@wp.func
def _ball_max_listed(
    p: wp.array2d(dtype=wp.vec2d),
    b: int,
    pt: wp.vec2d,
    nn: wp.vec2d,
    t: wp.float64,
    idx: wp.array3d(dtype=wp.int32),
    c: int,
    count: int,
):
    # max of the ball curvature over the points idx[b, c, :count], and where in the list.
    best = wp.float64(-1.0e300)
    arg = int(0)  # noqa: UP018
    for j in range(count):
        k = _ball(pt, nn, p[b, idx[b, c, j]], t)
        if k > best:
            best = k
            arg = j
    return best, arg


@wp.func
def _positive_or_inf(k: wp.float64) -> wp.float64:
    # Ball curvatures <= 0 mean no constraint at all (degenerate): never the best tangent.
    out = wp.float64(wp.inf)
    if k > wp.float64(0.0):
        out = k
    return out


@wp.func
def _gap(i: int, sc: wp.float64, fm: wp.float64) -> wp.float64:
    # Samples between index i and fractional index sc, the shorter way round (fm samples in all).
    gap = wp.abs(wp.float64(i) - sc)
    if gap >= fm:  # below fm, gap - fm floor(gap / fm) is gap itself
        gap = gap - fm * wp.floor(gap / fm)
    return wp.min(gap, fm - gap)


@wp.func
def _edge_distance2(a: wp.vec2d, nb: wp.vec2d, x: wp.vec2d) -> wp.float64:
    # Squared distance from x to the segment a-nb. The clamped projection parameter is only
    # divided out where it lies inside (0, 1): equal to clamp(num / len2, 0, 1) in every case.
    e = nb - a
    ax = x - a
    len2 = wp.dot(e, e)
    t = wp.float64(0.0)
    if len2 > wp.float64(0.0):
        num = wp.dot(ax, e)
        if num <= wp.float64(0.0):
            t = wp.float64(0.0)
        elif num >= len2:
            t = wp.float64(1.0)
        else:
            t = wp.clamp(num / len2, wp.float64(0.0), wp.float64(1.0))
    d = ax - t * e
    return wp.dot(d, d)


@wp.func
def _edge_crosses(a: wp.vec2d, nb: wp.vec2d, x: wp.vec2d) -> int:
    # Does the ray from x towards +x cross the segment a-nb (even-odd rule)?
    e = nb - a
    ay = a[1]
    by = a[1] + e[1]
    out = int(0)  # noqa: UP018
    if (ay > x[1]) != (by > x[1]):
        xc = a[0] + (x[1] - ay) * e[0] / e[1]
        if x[0] < xc:
            out = 1
    return out


@wp.func
def _chain_boxes(
    pts: wp.array2d(dtype=wp.vec2d), b: int, chain: int, boxes: wp.array2d(dtype=wp.vec4d)
) -> wp.float64:
    # Bounding box (x_min, x_max, y_min, y_max) of each chain of ``chain`` edges (its points and the
    # end point of its last edge); returns the largest coordinate magnitude (a length scale).
    m = pts.shape[1]
    scale = wp.float64(0.0)
    for g in range((m + chain - 1) // chain):
        e0 = g * chain
        e1 = wp.min(e0 + chain, m)
        q = pts[b, e0]
        box = wp.vec4d(q[0], q[0], q[1], q[1])
        for k in range(e0 + 1, e1 + 1):
            kk = k
            if kk == m:
                kk = 0
            q = pts[b, kk]
            box = wp.vec4d(
                wp.min(box[0], q[0]), wp.max(box[1], q[0]), wp.min(box[2], q[1]), wp.max(box[3], q[1])
            )
        boxes[b, g] = box
        scale = wp.max(scale, wp.max(wp.max(wp.abs(box[0]), wp.abs(box[1])),
                                     wp.max(wp.abs(box[2]), wp.abs(box[3]))))
    return scale


@wp.func
def _reach2(best_far: wp.float64, tol: wp.float64) -> wp.float64:
    # Chains whose box is farther than this (squared) from the centre cannot hold an edge as near as
    # best_far: margins of 1e-12 relative and ``tol`` absolute, far beyond the roundings involved.
    out = wp.float64(1.0e300)
    if best_far < wp.float64(1.0e300):
        r = wp.sqrt(best_far) * wp.float64(1.0 + 1.0e-12) + tol
        out = r * r
    return out


@wp.func
def _centre_distance(
    pts: wp.array2d(dtype=wp.vec2d),
    boxes: wp.array2d(dtype=wp.vec4d),
    b: int,
    x: wp.vec2d,
    sc: wp.float64,
    own: wp.float64,
    chain: int,
    tol: wp.float64,
    seed: int,
):
    # Exact distance from x to the closed polygon, the nearest edge among those at least ``own``
    # samples from index sc (the ball's own tangent point; ties: the first), and whether x is
    # inside (even-odd rule). Edge ``seed`` (one that is probably near, or -1) is measured first;
    # then a chain of edges is only visited where its bounding box could hold a nearer edge or a
    # crossing of the ray from x: the same numbers as visiting every edge.
    m = pts.shape[1]
    fm = wp.float64(m)
    best = wp.float64(1.0e300)
    best_far = wp.float64(1.0e300)
    arg = int(0)  # noqa: UP018
    crossings = int(0)  # noqa: UP018
    if seed >= 0:
        s1 = seed + 1
        if s1 == m:
            s1 = 0
        d2 = _edge_distance2(pts[b, seed], pts[b, s1], x)
        best = wp.min(best, d2)
        if _gap(seed, sc, fm) >= own:
            best_far = d2
            arg = seed
    reach2 = _reach2(best_far, tol)
    for g in range((m + chain - 1) // chain):
        box = boxes[b, g]
        dx = wp.max(wp.max(box[0] - x[0], x[0] - box[1]), wp.float64(0.0))
        dy = wp.max(wp.max(box[2] - x[1], x[1] - box[3]), wp.float64(0.0))
        near = dx * dx + dy * dy <= reach2
        ray = x[1] >= box[2] - tol and x[1] <= box[3] + tol and x[0] <= box[1] + tol
        if near or ray:
            e0 = g * chain
            e1 = wp.min(e0 + chain, m)
            a = pts[b, e0]
            for i in range(e0, e1):
                i1 = i + 1
                if i1 == m:
                    i1 = 0
                nb = pts[b, i1]
                if near:
                    d2 = _edge_distance2(a, nb, x)
                    best = wp.min(best, d2)
                    if _gap(i, sc, fm) >= own and (d2 < best_far or (d2 == best_far and i < arg)):
                        best_far = d2
                        arg = i
                        reach2 = _reach2(best_far, tol)
                if ray:
                    crossings += _edge_crosses(a, nb, x)
                a = nb
    return wp.sqrt(best), arg, crossings % 2


@wp.func
def _turn(a: wp.vec2d, b: wp.vec2d, c: wp.vec2d) -> wp.float64:
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


@wp.func
def _melkman_area(q: wp.array2d(dtype=wp.vec2d), b: int, dq: wp.array2d(dtype=wp.int32)) -> wp.float64:
    # Convex-hull area of a SIMPLE closed polygon in O(M) (Melkman's deque), or -1 where the start
    # is degenerate. ``q``: the points minus their mean, as `hull_area` centres them. The walk starts at the
    # lexicographically smallest point (a hull vertex) and the area is summed counter-clockwise
    # from it: the vertices and order of the monotone chain, so the sum is the same sum.
    m = q.shape[1]
    lo = int(0)  # noqa: UP018
    plo = q[b, 0]
    for i in range(1, m):
        qi = q[b, i]
        if qi[0] < plo[0] or (qi[0] == plo[0] and qi[1] < plo[1]):
            lo = i
            plo = qi
    i1 = _wrap(lo + 1, m)
    i2 = _wrap(lo + 2, m)
    first = _turn(plo, q[b, i1], q[b, i2])
    area = wp.float64(-1.0)
    if first != wp.float64(0.0):
        bot = m - 2
        top = bot + 3
        dq[b, bot] = i2
        dq[b, top] = i2
        if first > wp.float64(0.0):
            dq[b, bot + 1] = lo
            dq[b, bot + 2] = i1
        else:
            dq[b, bot + 1] = i1
            dq[b, bot + 2] = lo
        ok = int(1)  # noqa: UP018
        zero = wp.float64(0.0)
        for k in range(3, m):
            if ok == 1:
                j = _wrap(lo + k, m)
                qj = q[b, j]
                in_bot = _turn(q[b, dq[b, bot]], q[b, dq[b, bot + 1]], qj) > wp.float64(0.0)
                in_top = _turn(q[b, dq[b, top - 1]], q[b, dq[b, top]], qj) > wp.float64(0.0)
                if not (in_bot and in_top):
                    while bot + 2 < top and _turn(q[b, dq[b, bot]], q[b, dq[b, bot + 1]], qj) <= zero:
                        bot += 1
                    bot -= 1
                    dq[b, bot] = j
                    while top - 2 > bot and _turn(q[b, dq[b, top - 1]], q[b, dq[b, top]], qj) <= zero:
                        top -= 1
                    top += 1
                    dq[b, top] = j
                    if top - bot < 3:
                        ok = 0
        start = int(-1)  # noqa: UP018
        for i in range(bot, top):
            if dq[b, i] == lo and start < 0:
                start = i
        if ok == 1 and start >= 0:
            n_h = top - bot
            s = wp.float64(0.0)
            for i in range(n_h):
                ia = start + i
                if ia >= top:
                    ia = ia - n_h
                ic = ia + 1
                if ic >= top:
                    ic = ic - n_h
                a = q[b, dq[b, ia]]
                c = q[b, dq[b, ic]]
                s += a[0] * c[1] - c[0] * a[1]
            area = wp.float64(0.5) * s
    return area


@wp.func
def _orient(a: wp.vec2d, b: wp.vec2d, c: wp.vec2d) -> wp.float64:
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


@wp.func
def _cross_edges(pts: wp.array2d(dtype=wp.vec2d), b: int, k1: int, k2: int) -> int:
    # Do edges k1 and k2 (edge k joins points k and k + 1) share a point? Neighbours never count.
    m = pts.shape[1]
    diff = wp.abs(k1 - k2)  # both in [0, m): already modulo m
    result = int(0)  # noqa: UP018
    if diff > 1 and diff != m - 1:
        a = pts[b, k1]
        a2 = pts[b, _wrap(k1 + 1, m)]
        c = pts[b, k2]
        c2 = pts[b, _wrap(k2 + 1, m)]
        o1 = _orient(a, a2, c)
        o2 = _orient(a, a2, c2)
        o3 = _orient(c, c2, a)
        o4 = _orient(c, c2, a2)
        box = (
            wp.min(a[0], a2[0]) <= wp.max(c[0], c2[0])
            and wp.min(c[0], c2[0]) <= wp.max(a[0], a2[0])
            and wp.min(a[1], a2[1]) <= wp.max(c[1], c2[1])
            and wp.min(c[1], c2[1]) <= wp.max(a[1], a2[1])
        )
        if o1 * o2 <= wp.float64(0.0) and o3 * o4 <= wp.float64(0.0) and box:
            result = 1
    return result


@wp.func
def _chain_turn(
    pts: wp.array2d(dtype=wp.vec2d), b: int, chain: int, g: int, turn: wp.array2d(dtype=wp.float64)
) -> wp.float64:
    # Total absolute turning of chain g at its vertices, as the test defines it (sum of |atan2|),
    # computed once and kept in turn[b, g] (which holds minus a bound until then).
    out = turn[b, g]
    if out <= wp.float64(0.0):
        m = pts.shape[1]
        e0 = g * chain
        e1 = wp.min(e0 + chain, m)
        tsum = wp.float64(0.0)
        for k in range(e0, e1):
            ep = pts[b, k] - pts[b, _wrap(k - 1, m)]
            en = pts[b, _wrap(k + 1, m)] - pts[b, k]
            tsum += wp.abs(wp.atan2(ep[0] * en[1] - ep[1] * en[0], wp.dot(ep, en)))
        turn[b, g] = tsum
        out = tsum
    return out


@wp.func
def _self_intersects(
    pts: wp.array2d(dtype=wp.vec2d),
    b: int,
    chain: int,
    centre: wp.array2d(dtype=wp.vec2d),
    radius: wp.array2d(dtype=wp.float64),
    turn: wp.array2d(dtype=wp.float64),
) -> int:
    # Chains of `chain` edges: non-neighbouring chains are tested edge by edge only where their
    # bounding circles overlap; neighbouring chains only when their total absolute turning reaches
    # pi (below it the pair is monotone in some direction, hence simple).
    m = pts.shape[1]
    g_n = (m + chain - 1) // chain
    for g in range(g_n):
        e0 = g * chain
        e1 = wp.min(e0 + chain, m)
        a = pts[b, e0]
        z = pts[b, _wrap(e1, m)]
        c = wp.float64(0.5) * (a + z)
        # the largest distance is the root of the largest square (sqrt is monotone)
        r2 = wp.float64(0.0)
        for k in range(e0, e1 + 1):
            d = pts[b, _wrap(k, m)] - c
            r2 = wp.max(r2, wp.dot(d, d))
        # an upper bound of the chain's total absolute turning: |atan2(y, x)| <= |y| / x for x > 0
        bound = wp.float64(0.0)
        for k in range(e0, e1):
            ep = pts[b, k] - pts[b, _wrap(k - 1, m)]
            en = pts[b, _wrap(k + 1, m)] - pts[b, k]
            x = wp.dot(ep, en)
            if x > wp.float64(0.0):
                bound += wp.abs(ep[0] * en[1] - ep[1] * en[0]) / x
            else:
                bound += wp.float64(wp.pi)
        centre[b, g] = c
        radius[b, g] = wp.sqrt(r2)
        turn[b, g] = -bound  # minus a bound until `_chain_turn` needs the turning itself
    found = int(0)  # noqa: UP018
    for g1 in range(g_n):
        for g2 in range(g1 + 1, g_n):
            if found == 0:
                adjacent = g2 == g1 + 1 or (g1 == 0 and g2 == g_n - 1)
                test = int(0)  # noqa: UP018
                if adjacent:
                    # the bounds settle pairs clearly below pi; the others take the turning itself
                    # (|turn| is the bound, or the turning where it is known already)
                    upper = wp.abs(turn[b, g1]) + wp.abs(turn[b, g2])
                    if upper >= wp.float64(wp.pi) * wp.float64(1.0 - 1.0e-6):
                        t1 = _chain_turn(pts, b, chain, g1, turn)
                        t2 = _chain_turn(pts, b, chain, g2, turn)
                        if t1 + t2 >= wp.float64(wp.pi):
                            test = 1
                else:
                    v = centre[b, g1] - centre[b, g2]
                    reach = radius[b, g1] + radius[b, g2]
                    lo = reach * wp.float64(SQUARED_LOW)
                    hi = reach * wp.float64(SQUARED_HIGH)
                    d2 = wp.dot(v, v)
                    if d2 <= lo * lo:
                        test = 1
                    elif not (d2 > hi * hi):  # noqa: SIM102 (Warp evaluates both sides of `and`)
                        if wp.length(v) <= reach:
                            test = 1
                if test == 1:
                    lo1 = g1 * chain
                    hi1 = wp.min(lo1 + chain, m)
                    lo2 = g2 * chain
                    hi2 = wp.min(lo2 + chain, m)
                    for k1 in range(lo1, hi1):
                        for k2 in range(lo2, hi2):
                            if _cross_edges(pts, b, k1, k2) == 1:
                                found = 1
                    if adjacent:  # also inside each chain of the pair
                        for k1 in range(lo1, hi1):
                            for k2 in range(k1 + 2, hi1):
                                if _cross_edges(pts, b, k1, k2) == 1:
                                    found = 1
                        for k1 in range(lo2, hi2):
                            for k2 in range(k1 + 2, hi2):
                                if _cross_edges(pts, b, k1, k2) == 1:
                                    found = 1
    return found


@wp.kernel
def _analyse_kernel(
    p: wp.array2d(dtype=wp.vec2d),
    h: wp.array2d(dtype=wp.float64),
    c1: wp.array2d(dtype=wp.vec2d),
    c2: wp.array2d(dtype=wp.vec2d),
    c3: wp.array2d(dtype=wp.vec2d),
    normals: wp.array2d(dtype=wp.vec2d),
    orient: wp.array(dtype=wp.float64),
    tol: wp.array(dtype=wp.float64),
    offsets: wp.array2d(dtype=wp.float64),
    steps: wp.array(dtype=wp.int32),
    si: int,
    sj: int,
    win: int,
    own: wp.float64,
    do_inscribed: int,
    do_hull: int,
    chain: int,
    stamp_base: int,
    # scratch (B, nI) for the coarse pass, (B, 4, *) for the candidates
    k_i: wp.array2d(dtype=wp.float64),
    j_i: wp.array2d(dtype=wp.int32),
    r_i: wp.array2d(dtype=wp.float64),
    score: wp.array2d(dtype=wp.float64),
    sampled: wp.array2d(dtype=wp.float64),
    place: wp.array2d(dtype=wp.float64),
    taken: wp.array2d(dtype=wp.int32),
    bind: wp.array2d(dtype=wp.int32),
    windows: wp.array3d(dtype=wp.int32),
    chain_centre: wp.array2d(dtype=wp.vec2d),
    chain_radius: wp.array2d(dtype=wp.float64),
    chain_turn: wp.array2d(dtype=wp.float64),
    deque: wp.array2d(dtype=wp.int32),
    centred: wp.array2d(dtype=wp.vec2d),
    boxes: wp.array2d(dtype=wp.vec4d),
    marks: wp.array2d(dtype=wp.int32),
    groups: wp.array2d(dtype=wp.vec3d),
    # outputs
    r_max: wp.array(dtype=wp.float64),
    centre: wp.array(dtype=wp.vec2d),
    resampled: wp.array2d(dtype=wp.vec2d),
    perimeter: wp.array(dtype=wp.float64),
    hull: wp.array(dtype=wp.float64),
    crosses: wp.array(dtype=wp.int32),
):
    b = wp.tid()
    m = p.shape[1]
    t = tol[b]
    o = orient[b]

    # ---- uniform arc-length resampling (the chord-length parameter stands in for arc length)
    total = wp.float64(0.0)
    for i in range(m):
        total = total + h[b, i]
    perimeter[b] = total
    step = total / wp.float64(m)
    k = int(0)  # noqa: UP018
    cum_k = wp.float64(0.0)
    cum_next = h[b, 0]
    for i in range(m):
        s = wp.float64(i) * step
        while k + 1 < m and cum_next <= s:
            k += 1
            cum_k = cum_next
            cum_next = cum_next + h[b, k]
        f = wp.clamp((s - cum_k) / h[b, k], wp.float64(0.0), wp.float64(1.0))
        resampled[b, i] = _point_at(p, h, c1, c2, c3, b, wp.float64(k) + f)

    # ---- self-intersection, then the hull (Melkman needs a simple polygon)
    if do_hull == 1:
        crossing = _self_intersects(p, b, chain, chain_centre, chain_radius, chain_turn)
        crosses[b] = crossing
        area = wp.float64(-1.0)
        if crossing == 0:
            sx = wp.float64(0.0)
            sy = wp.float64(0.0)
            for i in range(m):
                pi = p[b, i]
                sx = sx + pi[0]
                sy = sy + pi[1]
            mean = wp.vec2d(sx / wp.float64(m), sy / wp.float64(m))
            for i in range(m):
                centred[b, i] = p[b, i] - mean
            area = _melkman_area(centred, b, deque)
        hull[b] = area

    if do_inscribed == 1:
        near_scale = _chain_boxes(p, b, chain, boxes)
        near_tol = wp.float64(1.0e-9) * near_scale
        # ---- coarse pass: every si-th tangent point against every sj-th point
        n_i = k_i.shape[1]
        n_j = (m + sj - 1) // sj
        _ball_groups(p, b, sj, n_j, GROUP, groups)
        span = wp.float64(4.0) * near_scale
        hint = n_j // 2
        for i in range(n_i):
            kb, jb = _ball_max_strided(
                p, b, p[b, i * si], normals[b, i], t, sj, n_j, groups, GROUP, hint, span
            )
            k_i[b, i] = kb
            j_i[b, i] = jb
            hint = jb
            rb = wp.float64(0.0)
            if kb > wp.float64(0.0):
                rb = wp.float64(1.0) / kb
            r_i[b, i] = rb
        # ---- score each gap between coarse tangent points (crossing of the two binding lines)
        for g in range(n_i):
            g1 = (g + 1) % n_i
            ka0 = k_i[b, g]
            kb1 = k_i[b, g1]
            pg = p[b, g * si]
            ng = normals[b, g]
            p1 = p[b, g1 * si]
            n1 = normals[b, g1]
            qb = p[b, j_i[b, g1] * sj]
            qa = p[b, j_i[b, g] * sj]
            kb0 = _ball(pg, ng, qb, t)
            ka1 = _ball(p1, n1, qa, t)
            tt = (kb0 - ka0) / ((ka1 - ka0) - (kb1 - kb0))
            kx = ka0 + (ka1 - ka0) * tt
            est = wp.float64(0.0)
            if tt >= wp.float64(0.0) and tt <= wp.float64(1.0) and kx > wp.float64(0.0):
                est = wp.float64(1.0) / kx
            ra = r_i[b, g]
            r1 = r_i[b, g1]
            smp = wp.max(ra, r1)
            score[b, g] = wp.max(smp, est)
            sampled[b, g] = smp
            at = tt
            if not (est >= smp):
                at = wp.float64(1.0)
                if ra >= r1:
                    at = wp.float64(0.0)
            place[b, g] = at
            taken[b, g] = 0
        # ---- four candidate gaps from distinct places, each searched on its own
        best_all = wp.float64(0.0)
        best_c = wp.vec2d(wp.float64(0.0), wp.float64(0.0))
        s1 = steps[0]
        n_w = 2 * win + 1
        for c in range(4):
            pick = int(0)  # noqa: UP018
            top = wp.float64(0.0)
            for g in range(n_i):
                v = wp.float64(-1.0)
                if taken[b, g] == 0:
                    v = sampled[b, g]
                    if c < 3:
                        v = score[b, g]
                if g == 0 or v > top:
                    top = v
                    pick = g
            for g in range(n_i):
                dd = wp.abs(g - pick)
                dd = wp.min(dd, n_i - dd)
                if dd <= 2:
                    taken[b, g] = 1
            pos = wp.float64(0.5)
            if c < 3:
                pos = place[b, pick]
            sc = wp.float64(pick * si) + wp.float64(si) * pos
            # fine 1: tangent points every sample over +-si against every sj-th point
            # A place whose curvature against the last binding point alone (a lower bound of its
            # maximum) already exceeds the smallest so far cannot be the smallest: not scanned.
            kbest = wp.float64(0.0)
            qbest = int(0)  # noqa: UP018
            hint = j_i[b, pick]
            for q in range(s1):
                pt, nn = _frame_at(p, h, c1, c2, c3, b, sc + offsets[0, q], o)
                bind[b, q] = -1
                if q == 0 or not (_ball(pt, nn, p[b, hint * sj], t) > kbest):
                    kq, jq = _ball_max_strided(p, b, pt, nn, t, sj, n_j, groups, GROUP, hint, span)
                    bind[b, q] = jq
                    hint = jq
                    kq = _positive_or_inf(kq)
                    if q == 0 or kq < kbest:
                        kbest = kq
                        qbest = q
            for nbr in range(3):  # the binding points beside the best place are needed below
                qq = wp.clamp(qbest - 1 + nbr, 0, s1 - 1)
                if bind[b, qq] < 0:
                    pt, nn = _frame_at(p, h, c1, c2, c3, b, sc + offsets[0, qq], o)
                    kq, jq = _ball_max_strided(p, b, pt, nn, t, sj, n_j, groups, GROUP, bind[b, qbest], span)
                    bind[b, qq] = jq
            sc = sc + offsets[0, qbest]
            pt, nn = _frame_at(p, h, c1, c2, c3, b, sc, o)
            w = wp.float64(0.0)
            if wp.isfinite(kbest):
                w = wp.float64(1.0) / kbest
            x = pt + w * nn
            seed = bind[b, qbest] * sj  # the binding point: its edges are near the centre
            dist, edge, inside = _centre_distance(p, boxes, b, x, sc, own, chain, near_tol, seed)
            best_d = wp.float64(0.0)
            if inside == 1:
                best_d = dist
            best_x = x
            # windows of full resolution about the points binding at the best place and beside it;
            # only the largest curvature over them counts, so each point is listed once (``marks``)
            stamp = stamp_base + c + 1
            count = int(0)  # noqa: UP018
            for nbr in range(3):
                qq = wp.clamp(qbest - 1 + nbr, 0, s1 - 1)
                jb = bind[b, qq] * sj
                for wi in range(n_w):
                    jw = (jb - win + wi) % m
                    if jw < 0:
                        jw += m
                    if marks[b, jw] != stamp:
                        marks[b, jw] = stamp
                        windows[b, c, count] = jw
                        count += 1
            # fine 2-4 twice: the second time with the nearest place of the polygon added
            for sweep in range(2):
                for level in range(3):
                    if sweep == 0 or level > 0:
                        kbest = wp.float64(0.0)
                        qbest = int(0)  # noqa: UP018
                        hint = int(0)  # noqa: UP018
                        for q in range(steps[level + 1]):
                            pt, nn = _frame_at(p, h, c1, c2, c3, b, sc + offsets[level + 1, q], o)
                            if q == 0 or not (_ball(pt, nn, p[b, windows[b, c, hint]], t) > kbest):
                                kq, hint = _ball_max_listed(p, b, pt, nn, t, windows, c, count)
                                kq = _positive_or_inf(kq)
                                if q == 0 or kq < kbest:
                                    kbest = kq
                                    qbest = q
                        sc = sc + offsets[level + 1, qbest]
                pt, nn = _frame_at(p, h, c1, c2, c3, b, sc, o)
                w = wp.float64(0.0)
                if wp.isfinite(kbest):
                    w = wp.float64(1.0) / kbest
                x = pt + w * nn
                dist, edge, inside = _centre_distance(p, boxes, b, x, sc, own, chain, near_tol, edge)
                if inside == 0:
                    dist = wp.float64(0.0)  # only for degenerate input
                if dist > best_d:
                    best_d = dist
                    best_x = x
                if sweep == 0:
                    for wi in range(n_w):
                        jw = (edge - win + wi) % m
                        if jw < 0:
                            jw += m
                        if marks[b, jw] != stamp:
                            marks[b, jw] = stamp
                            windows[b, c, count] = jw
                            count += 1
            if c == 0 or best_d > best_all:
                best_all = best_d
                best_c = best_x
        r_max[b] = best_all
        centre[b] = best_c


GROUP = 8
"""Constraint points per bounding circle in the shrinking-ball scans."""


def coarse_step(m: int) -> int:
    """Spacing of the coarse tangent points of the inscribed-circle search on M points."""
    return max(1, m // 50)


@functools.lru_cache(maxsize=8)
def _linspaces(si: int) -> tuple[np.ndarray, np.ndarray]:
    # Offsets of the tangent searches, as np.linspace makes them (the same numbers to the bit):
    # fine 1 over +-si in 2 si + 1 steps, then +-2, +-0.4 (11 steps) and +-0.04 (5 steps).
    rows = [np.linspace(-float(si), float(si), 2 * si + 1), np.linspace(-2.0, 2.0, 11),
            np.linspace(-0.4, 0.4, 11), np.linspace(-0.04, 0.04, 5)]
    out = np.zeros((4, max(len(r) for r in rows)))
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    return out, np.array([len(r) for r in rows], dtype=np.int32)


def analyse(
    points: np.ndarray,
    h: np.ndarray,
    c1: np.ndarray,
    c2: np.ndarray,
    c3: np.ndarray,
    normals: np.ndarray | None,
    orient: np.ndarray | None,
    tol: np.ndarray | None,
    inscribed: bool = True,
    hull: bool = True,
    chain: int = 10,
) -> dict[str, np.ndarray]:
    """One pass of compiled geometry over B closed curves (B, M, 2) (centred near the origin) with
    their splines (`spline_fit`): see `warpgrain.shape.descriptors` for what each part is.

    Returns ``resampled`` (B, M, 2), the M points at uniform arc length, and ``perimeter`` (B,);
    with ``inscribed``: ``r_max`` (B,) and ``centre`` (B, 2) of the largest inscribed circle
    (``normals`` (B, n, 2): inward unit normals at the coarse tangent points, knots 0, s, 2 s, ...
    with s = max(1, M // 50) (`coarse_step`), ``orient`` (B,) +1 / -1 for counter- /
    clockwise, ``tol`` (B,) a round-off length); with ``hull``: ``self_intersects`` (B,) bool (the
    test of `self_intersects` with chains of ``chain`` edges; needs M >= 4 chain) and ``hull`` (B,),
    the convex-hull area where the curve is simple, NaN where it is not (there the caller takes
    the general `hull_area`)."""
    _init()
    B, M, _ = points.shape
    si = coarse_step(M)
    sj = max(1, M // 125)
    n_i = len(range(0, M, si))
    n_j = len(range(0, M, sj))
    offsets, steps = _linspaces(si)
    win = 2 * sj
    n_w = 2 * win + 1
    g_n = -(-M // chain)

    def make(cap: int) -> _Prepared:
        nb = cap if inscribed else 1
        nh = cap if hull else 1
        f64 = lambda *shape: _zeros(shape, wp.float64)  # noqa: E731
        i32 = lambda *shape: _zeros(shape, wp.int32)  # noqa: E731
        args = [
            _zeros((cap, M), wp.vec2d), f64(cap, M), _zeros((cap, M), wp.vec2d), _zeros((cap, M), wp.vec2d),
            _zeros((cap, M), wp.vec2d), _zeros((cap, n_i), wp.vec2d), f64(cap), f64(cap),
            _f64(offsets), wp.array(steps, dtype=wp.int32, device=_DEVICE),
            int(si), int(sj), int(win), float(2 * sj + 2), int(inscribed), int(hull), int(chain), 0,
            f64(nb, n_i), i32(nb, n_i), f64(nb, n_i), f64(nb, n_i), f64(nb, n_i), f64(nb, n_i), i32(nb, n_i),
            i32(nb, int(steps[0])), i32(nb, 4, 4 * n_w),
            _zeros((nh, g_n), wp.vec2d), f64(nh, g_n), f64(nh, g_n), i32(nh, 2 * M + 1),
            _zeros((nh, M), wp.vec2d),
            _zeros((nb, g_n), wp.vec4d), i32(nb, M), _zeros((nb, -(-n_j // GROUP)), wp.vec3d),
        ]
        outs = {"r_max": f64(cap), "centre": _zeros((cap,), wp.vec2d),
                "resampled": _zeros((cap, M), wp.vec2d), "perimeter": f64(cap), "hull": f64(cap),
                "crosses": i32(cap)}
        item = _Prepared(_analyse_kernel, cap, args, outs)
        item.stamp = 0
        item.marks = args[-2]
        return item

    item = _prepared(("analyse", M, bool(inscribed), bool(hull), int(chain)), B, make)
    # Window lists are deduplicated with marks stamped per call and candidate; the marks are only
    # cleared when the stamps would overflow.
    if item.stamp > 2**30:
        item.marks.zero_()
        item.stamp = 0
    inputs = {0: points, 1: h, 2: c1, 3: c2, 4: c3, 17: item.stamp}
    if inscribed:
        inputs.update({5: normals, 6: orient, 7: tol})
    item.stamp += 4
    want = ("resampled", "perimeter") + (("r_max", "centre") if inscribed else ()) + (
        ("hull", "crosses") if hull else ())
    out = item.run(B, inputs, want)
    res = {"resampled": out["resampled"], "perimeter": out["perimeter"]}
    if inscribed:
        res["r_max"] = out["r_max"]
        res["centre"] = out["centre"]
    if hull:
        area = out["hull"]
        res["self_intersects"] = out["crosses"].astype(bool)
        res["hull"] = np.where(area >= 0.0, area, np.nan)
    return res


# ============================================================================ smoothing width
@wp.kernel
def _bisect_kernel(
    power: wp.array2d(dtype=wp.float64),
    step2: wp.float64,
    allowed: wp.array(dtype=wp.float64),
    lo0: wp.float64,
    hi0: wp.float64,
    rounds: int,
    margin: wp.float64,
    lo_out: wp.array(dtype=wp.float64),
    hi_out: wp.array(dtype=wp.float64),
    top_out: wp.array(dtype=wp.int32),
    sure: wp.array(dtype=wp.int32),
):
    # The bisection of `warpgrain.shape.descriptors._smooth` for one curve: is the RMS displacement
    # sqrt(sum_n P_n (1 - g_n)^2), g_n = exp(-sigma^2 omega_n / 2), omega_n = step^2 (n^2 - 1), above
    # ``allowed``? Here harmonics n and -n share one gain and the gains come from the recurrence
    # g_{n+1} = g_n q^(2n+1), q = exp(-sigma^2 step^2 / 2), two products instead of an exponential
    # (relative error below ~1e-11 at n = 250); the sum is in another order than numpy's. So a
    # decision is only taken where the squared displacement is off the squared budget by more than
    # ``margin`` (relative; `MARGIN`), far beyond those errors; otherwise ``sure`` is 0 and numpy decides that
    # curve. The bounds lo, hi move exactly as there (same decisions, same arithmetic).
    b = wp.tid()
    m = power.shape[1]
    a2 = allowed[b] * allowed[b]
    above = a2 * (wp.float64(1.0) + margin)
    below = a2 * (wp.float64(1.0) - margin)
    lo = lo0
    hi = hi0
    ok = int(1)  # noqa: UP018
    top = int(0)  # noqa: UP018
    for r in range(rounds + 1):
        if ok == 1:
            mid = hi
            if r > 0:
                mid = wp.float64(0.5) * (lo + hi)
            sigma = wp.exp(mid)
            q = wp.exp(wp.float64(-0.5) * (sigma * sigma) * step2)
            q2 = q * q
            ratio = q * q2  # g_2 / g_1 = q^3
            g = wp.float64(1.0)  # g_1 (omega_0 = omega_1 = 0: no loss on harmonics 0 and +-1)
            total = wp.float64(0.0)
            for k in range(2, m // 2 + 1):
                # below 1e-17, 1 - g is 1 exactly: the gain is no longer followed (it would only
                # become subnormal, which is slow, on the way to 0)
                if g > wp.float64(1.0e-17):
                    g = g * ratio
                    ratio = ratio * q2
                pk = power[b, k]
                if 2 * k != m:
                    pk = pk + power[b, m - k]
                loss = wp.float64(1.0) - g
                total = total + pk * (loss * loss)
            over = int(0)  # noqa: UP018
            if total > above:
                over = 1
            elif not (total < below):
                ok = 0
            if r == 0:
                top = 1 - over
            elif over == 1:
                hi = mid
            else:
                lo = mid
    lo_out[b] = lo
    hi_out[b] = hi
    top_out[b] = top
    sure[b] = ok


MARGIN = 1.0e-9
"""Relative band about the squared smoothing budget inside which `bisect` leaves the decision to
numpy (the kernel's squared displacement is within ~1e-11 relative of numpy's)."""


def bisect(
    power: np.ndarray, step: float, allowed: np.ndarray, lo: float, hi: float, rounds: int,
    margin: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`_bisect_kernel` over B curves: power (B, M) of the harmonics (numpy's FFT order), the
    angular step 2 pi / M, allowed (B,) RMS displacements; log widths from lo, hi (samples).
    Returns lo, hi (B,), top (B,) bool (the widest width is within budget) and sure (B,) bool
    (False: a decision was within ``margin`` (default `MARGIN`) of the budget, left to numpy)."""
    _init()
    B, M = power.shape

    def make(cap: int) -> _Prepared:
        args = [_zeros((cap, M), wp.float64), float(step) ** 2, _zeros((cap,), wp.float64),
                float(lo), float(hi), int(rounds), float(margin)]
        outs = {"lo": _zeros((cap,), wp.float64), "hi": _zeros((cap,), wp.float64),
                "top": _zeros((cap,), wp.int32), "sure": _zeros((cap,), wp.int32)}
        return _Prepared(_bisect_kernel, cap, args, outs)

    margin = MARGIN if margin is None else margin
    key = ("bisect", M, float(step), float(lo), float(hi), int(rounds), float(margin))
    out = _prepared(key, B, make).run(B, {0: power, 2: allowed})
    return out["lo"], out["hi"], out["top"].astype(bool), out["sure"].astype(bool)


@wp.kernel
def _hull_area_kernel(
    pts: wp.array2d(dtype=wp.vec2d),
    order: wp.array2d(dtype=wp.int32),
    stack: wp.array2d(dtype=wp.vec2d),
    area: wp.array(dtype=wp.float64),
):
    # Andrew's monotone chain on points sorted by (x, y): lower hull left to right, then upper
    # hull right to left, on one stack; the shoelace of the stack is the hull's area.
    b = wp.tid()
    m = pts.shape[1]
    k = int(0)  # noqa: UP018 (Warp: a typed, mutable loop variable)
    for ii in range(m):
        p = pts[b, order[b, ii]]
        while k >= 2 and _turn(stack[b, k - 2], stack[b, k - 1], p) <= wp.float64(0.0):
            k -= 1
        stack[b, k] = p
        k += 1
    lower = k + 1
    for jj in range(m - 1):
        p = pts[b, order[b, m - 2 - jj]]
        while k >= lower and _turn(stack[b, k - 2], stack[b, k - 1], p) <= wp.float64(0.0):
            k -= 1
        stack[b, k] = p
        k += 1
    s = wp.float64(0.0)
    for i in range(k - 1):  # the last stack entry repeats the first
        a = stack[b, i]
        c = stack[b, i + 1]
        s += a[0] * c[1] - c[0] * a[1]
    area[b] = wp.float64(0.5) * s


def hull_area(points: np.ndarray) -> np.ndarray:
    """Convex-hull area (B,) of point sets (B, M, 2) (exact: monotone chain per set)."""
    _init()
    p = np.asarray(points, dtype=np.float64)
    B, M, _ = p.shape
    q = p - p.mean(axis=1, keepdims=True)
    order = np.lexsort((q[..., 1], q[..., 0]), axis=1).astype(np.int32)
    stack = wp.empty((B, 2 * M + 1), dtype=wp.vec2d, device=_DEVICE)
    area = wp.empty(B, dtype=wp.float64, device=_DEVICE)
    wp.launch(
        _hull_area_kernel,
        dim=B,
        inputs=[_vec2(q), wp.array(order, dtype=wp.int32, device=_DEVICE), stack],
        outputs=[area],
        device=_DEVICE,
    )
    return area.numpy()


@wp.func
def _shorter(d2: wp.float64, lo2: wp.float64, hi2: wp.float64, v: wp.vec2d, limit: wp.float64) -> bool:
    # wp.length(v) < limit, given d2 = |v|^2 and the squares lo2, hi2 of limit * (1 -+ 2^-40): the
    # square root is only taken where d2 is too close to the limit for the margin to decide.
    out = False
    if d2 < lo2:
        out = True
    elif not (d2 > hi2):
        out = wp.length(v) < limit
    return out


@wp.kernel
def _bottleneck_kernel(
    pts: wp.array2d(dtype=wp.vec2d),
    arc: wp.array2d(dtype=wp.float64),
    perim: wp.array(dtype=wp.float64),
    thr: wp.array(dtype=wp.float64),
    factor: wp.float64,
    step: int,
    out: wp.array(dtype=wp.int32),
):
    # Two levels, as batch_bottleneck_numpy: every step-th point against every other gives the
    # answer where it is clear; pairs within the coarse spacing of the limits are re-tested on
    # full-resolution windows (+-step) about the two coarse points. The cheap arc condition is
    # tested first and distances are compared squared (`_shorter`): the same decisions.
    b = wp.tid()
    m = pts.shape[1]
    t = thr[b]
    lim = factor * t
    per = perim[b]
    q = (m + step - 1) // step
    slack = wp.float64(0.0)
    for k in range(q):
        nxt = per
        if k + 1 < q:
            nxt = arc[b, (k + 1) * step]
        slack = wp.max(slack, wp.float64(0.5) * (nxt - arc[b, k * step]))
    t2 = t + wp.float64(2.0) * slack
    lim2 = lim - wp.float64(2.0) * slack
    lo = t * wp.float64(SQUARED_LOW)
    hi = t * wp.float64(SQUARED_HIGH)
    lo_t = lo * lo
    hi_t = hi * hi
    lo = t2 * wp.float64(SQUARED_LOW)
    hi = t2 * wp.float64(SQUARED_HIGH)
    lo_t2 = lo * lo
    hi_t2 = hi * hi
    found = int(0)  # noqa: UP018 (Warp: a typed, mutable loop variable)
    for ia in range(q):
        for ic in range(ia + 1, q):
            if found == 0:
                i0 = ia * step
                j0 = ic * step
                sep = wp.abs(arc[b, i0] - arc[b, j0])
                sep = wp.min(sep, per - sep)
                if sep > lim2:  # both tests below need it (lim2 <= lim)
                    v = pts[b, i0] - pts[b, j0]
                    d2 = wp.dot(v, v)
                    if sep > lim and _shorter(d2, lo_t, hi_t, v, t):
                        found = 1
                    elif _shorter(d2, lo_t2, hi_t2, v, t2):
                        for wi in range(2 * step + 1):
                            if found == 0:
                                i = (i0 - step + wi + m) % m
                                pi = pts[b, i]
                                ai = arc[b, i]
                                j = (j0 - step + m) % m
                                for _wj in range(2 * step + 1):
                                    ss = wp.abs(ai - arc[b, j])
                                    ss = wp.min(ss, per - ss)
                                    if ss > lim:
                                        vv = pi - pts[b, j]
                                        if _shorter(wp.dot(vv, vv), lo_t, hi_t, vv, t):
                                            found = 1
                                    j += 1
                                    if j == m:
                                        j = 0
    out[b] = found


def bottleneck(
    points: np.ndarray, arc: np.ndarray, perim: np.ndarray, thr: np.ndarray, factor: float, step: int
) -> np.ndarray:
    """(B,) bool bottleneck flags; see `warpgrain.shape.validity.batch_bottleneck`."""
    _init()
    B, M, _ = points.shape

    def make(cap: int) -> _Prepared:
        args = [_zeros((cap, M), wp.vec2d), _zeros((cap, M), wp.float64), _zeros((cap,), wp.float64),
                _zeros((cap,), wp.float64), 0.0, int(step)]
        return _Prepared(_bottleneck_kernel, cap, args, {"out": _zeros((cap,), wp.int32)})

    inputs = {0: points, 1: arc, 2: perim, 3: thr, 4: float(factor)}
    return _prepared(("bottleneck", M, int(step)), B, make).run(B, inputs)["out"].astype(bool)


@wp.kernel
def _self_intersect_kernel(
    pts: wp.array2d(dtype=wp.vec2d),
    chain: int,
    centre: wp.array2d(dtype=wp.vec2d),
    radius: wp.array2d(dtype=wp.float64),
    turn: wp.array2d(dtype=wp.float64),
    out: wp.array(dtype=wp.int32),
):
    b = wp.tid()
    out[b] = _self_intersects(pts, b, chain, centre, radius, turn)


def self_intersects(points: np.ndarray, chain: int) -> np.ndarray:
    """(B,) bool self-intersection flags; see `warpgrain.shape.validity.batch_self_intersects`."""
    _init()
    B, M, _ = points.shape
    g_n = -(-M // chain)
    out = wp.empty(B, dtype=wp.int32, device=_DEVICE)
    wp.launch(
        _self_intersect_kernel,
        dim=B,
        inputs=[
            _vec2(points),
            int(chain),
            wp.empty((B, g_n), dtype=wp.vec2d, device=_DEVICE),
            wp.empty((B, g_n), dtype=wp.float64, device=_DEVICE),
            wp.empty((B, g_n), dtype=wp.float64, device=_DEVICE),
        ],
        outputs=[out],
        device=_DEVICE,
    )
    return out.numpy().astype(bool)
