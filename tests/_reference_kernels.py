"""FROZEN REFERENCE, not production code: warpgrain/shape/_kernels.py as of commit 064ca0c, the
Warp kernels of the shape descriptors before the GA-speed work of issue 15.

tests/test_descriptors_fast.py computes R, C, A (and the GA's cost terms) with this code and with
the production code and requires the same numbers. Only the module docstring differs from the
original; do not change it (a change would move the reference).

Original docstring follows.

Compiled inner loops of the batched shape descriptors: NVIDIA Warp kernels run on the CPU.

The genetic algorithm costs 50 curves of 500 points every generation; in numpy the two all-pairs
loops below (shrinking-ball curvatures, convex hulls) dominate that cost, because numpy pays for
every temporary array. Here each is one serial CPU kernel (Warp runs CPU kernels on one thread, so
the GA's one-process-per-core parallelism is unaffected). Imported lazily by
`warpgrain.shape.descriptors`; the numpy versions there remain the reference the tests compare
against.
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.config.quiet = True
if hasattr(wp, "LOG_WARNING"):
    wp.config.log_level = wp.LOG_WARNING  # Warp >= 1.12: no "initialized" / "module loaded" chatter
_DEVICE = "cpu"
_ready = False


def _init() -> None:
    """Initialise Warp once. Its native library prints a CUDA-driver notice straight to file
    descriptor 2 on machines without a GPU; that notice would land in the stderr of every
    `warpgrain describe`, so fd 2 points at /dev/null while Warp initialises (Python errors raised
    by wp.init still propagate and print after it is restored)."""
    global _ready
    if _ready:
        return
    import os
    import sys

    sys.stderr.flush()
    saved = os.dup(2)
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 2)
        os.close(devnull)
        wp.init()
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    _ready = True


@wp.kernel
def _ball_max_kernel(
    pi: wp.array2d(dtype=wp.vec2d),
    ni: wp.array2d(dtype=wp.vec2d),
    pj: wp.array2d(dtype=wp.vec2d),
    tol: wp.array(dtype=wp.float64),
    kmax: wp.array2d(dtype=wp.float64),
    jarg: wp.array2d(dtype=wp.int32),
):
    g, q = wp.tid()
    p = pi[g, q]
    n = ni[g, q]
    t = tol[g]
    best = wp.float64(-1.0e300)
    arg = int(0)  # noqa: UP018 (Warp: a typed, mutable loop variable)
    for j in range(pj.shape[1]):
        d = pj[g, j] - p
        k = (wp.float64(2.0) * wp.dot(n, d) - t) / (wp.dot(d, d) + t * t)
        if k > best:
            best = k
            arg = j
    kmax[g, q] = best
    jarg[g, q] = arg


@wp.func
def _turn(a: wp.vec2d, b: wp.vec2d, c: wp.vec2d) -> wp.float64:
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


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


@wp.kernel
def _centre_kernel(
    pts: wp.array2d(dtype=wp.vec2d),
    centres: wp.array2d(dtype=wp.vec2d),
    s: wp.array2d(dtype=wp.float64),
    own: wp.float64,
    dist: wp.array2d(dtype=wp.float64),
    edge: wp.array2d(dtype=wp.int32),
    inside: wp.array2d(dtype=wp.int32),
):
    # Exact distance from a centre to the closed polygon, whether the centre is inside (even-odd
    # rule), and the nearest edge among those more than ``own`` samples from index s (the ball's
    # own tangent point).
    b, c = wp.tid()
    m = pts.shape[1]
    x = centres[b, c]
    best = wp.float64(1.0e300)
    best_far = wp.float64(1.0e300)
    arg = int(0)  # noqa: UP018 (Warp: a typed, mutable loop variable)
    crossings = int(0)  # noqa: UP018
    sc = s[b, c]
    fm = wp.float64(m)
    for i in range(m):
        a = pts[b, i]
        e = pts[b, (i + 1) % m] - a
        ax = x - a
        len2 = wp.dot(e, e)
        t = wp.float64(0.0)
        if len2 > wp.float64(0.0):
            t = wp.clamp(wp.dot(ax, e) / len2, wp.float64(0.0), wp.float64(1.0))
        d = ax - t * e
        d2 = wp.dot(d, d)
        best = wp.min(best, d2)
        gap = wp.abs(wp.float64(i) - sc)
        gap = gap - fm * wp.floor(gap / fm)
        gap = wp.min(gap, fm - gap)
        if gap >= own and d2 < best_far:
            best_far = d2
            arg = i
        ay = a[1]
        by = a[1] + e[1]
        if (ay > x[1]) != (by > x[1]):
            xc = a[0] + (x[1] - ay) * e[0] / e[1]
            if x[0] < xc:
                crossings += 1
    dist[b, c] = wp.sqrt(best)
    edge[b, c] = arg
    inside[b, c] = crossings % 2


def centre_distance(
    points: np.ndarray, centres: np.ndarray, s: np.ndarray, own: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For centres (B, C, 2) and closed polygons (B, M, 2): exact distance to the polygon (B, C),
    the nearest edge at least ``own`` samples away from fractional index s (B, C), and whether the
    centre is inside (B, C) bool."""
    _init()
    B, C = centres.shape[:2]
    dist = wp.empty((B, C), dtype=wp.float64, device=_DEVICE)
    edge = wp.empty((B, C), dtype=wp.int32, device=_DEVICE)
    inside = wp.empty((B, C), dtype=wp.int32, device=_DEVICE)
    wp.launch(
        _centre_kernel,
        dim=(B, C),
        inputs=[
            _vec2(points),
            _vec2(centres),
            wp.array(np.ascontiguousarray(s, dtype=np.float64), device=_DEVICE),
            float(own),
        ],
        outputs=[dist, edge, inside],
        device=_DEVICE,
    )
    return dist.numpy(), edge.numpy(), inside.numpy().astype(bool)


def _vec2(a: np.ndarray) -> wp.array:
    # The kernels only read their inputs, so a contiguous numpy array is shared, not copied.
    return wp.array(np.ascontiguousarray(a, dtype=np.float64), dtype=wp.vec2d, device=_DEVICE, copy=False)


def ball_max(
    pi: np.ndarray, ni: np.ndarray, pj: np.ndarray, tol: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """For groups g: tangent points pi (G, Q, 2) with inward unit normals ni (G, Q, 2), constraint
    points pj (G, J, 2) and round-off length tol (G,): the largest inverse shrinking-ball radius
    max_j (2 n.d - tol) / (|d|^2 + tol^2), d = pj - pi, as (G, Q) float64, and its j (G, Q) int."""
    _init()
    G, Q = pi.shape[:2]
    kmax = wp.empty((G, Q), dtype=wp.float64, device=_DEVICE)
    jarg = wp.empty((G, Q), dtype=wp.int32, device=_DEVICE)
    wp.launch(
        _ball_max_kernel,
        dim=(G, Q),
        inputs=[
            _vec2(pi),
            _vec2(ni),
            _vec2(pj),
            wp.array(np.ascontiguousarray(tol, dtype=np.float64), device=_DEVICE),
        ],
        outputs=[kmax, jarg],
        device=_DEVICE,
    )
    return kmax.numpy(), jarg.numpy()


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
    # full-resolution windows (+-step) about the two coarse points.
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
    found = int(0)  # noqa: UP018 (Warp: a typed, mutable loop variable)
    for ia in range(q):
        for ic in range(ia + 1, q):
            if found == 0:
                i0 = ia * step
                j0 = ic * step
                d = wp.length(pts[b, i0] - pts[b, j0])
                sep = wp.abs(arc[b, i0] - arc[b, j0])
                sep = wp.min(sep, per - sep)
                if d < t and sep > lim:
                    found = 1
                elif d < t + wp.float64(2.0) * slack and sep > lim - wp.float64(2.0) * slack:
                    for wi in range(2 * step + 1):
                        for wj in range(2 * step + 1):
                            i = (i0 - step + wi + m) % m
                            j = (j0 - step + wj + m) % m
                            dd = wp.length(pts[b, i] - pts[b, j])
                            ss = wp.abs(arc[b, i] - arc[b, j])
                            ss = wp.min(ss, per - ss)
                            if dd < t and ss > lim:
                                found = 1
    out[b] = found


def bottleneck(
    points: np.ndarray, arc: np.ndarray, perim: np.ndarray, thr: np.ndarray, factor: float, step: int
) -> np.ndarray:
    """(B,) bool bottleneck flags; see `warpgrain.shape.validity.batch_bottleneck`."""
    _init()
    B = points.shape[0]
    out = wp.empty(B, dtype=wp.int32, device=_DEVICE)
    f64 = lambda a: wp.array(np.ascontiguousarray(a, dtype=np.float64), device=_DEVICE)  # noqa: E731
    wp.launch(
        _bottleneck_kernel,
        dim=B,
        inputs=[_vec2(points), f64(arc), f64(perim), f64(thr), float(factor), int(step)],
        outputs=[out],
        device=_DEVICE,
    )
    return out.numpy().astype(bool)


@wp.func
def _orient(a: wp.vec2d, b: wp.vec2d, c: wp.vec2d) -> wp.float64:
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


@wp.func
def _cross_edges(pts: wp.array2d(dtype=wp.vec2d), b: int, k1: int, k2: int) -> int:
    # Do edges k1 and k2 (edge k joins points k and k + 1) share a point? Neighbours never count.
    m = pts.shape[1]
    diff = wp.abs(k1 - k2) % m
    result = int(0)  # noqa: UP018
    if diff > 1 and diff != m - 1:
        a = pts[b, k1]
        a2 = pts[b, (k1 + 1) % m]
        c = pts[b, k2]
        c2 = pts[b, (k2 + 1) % m]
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


@wp.kernel
def _self_intersect_kernel(
    pts: wp.array2d(dtype=wp.vec2d),
    chain: int,
    centre: wp.array2d(dtype=wp.vec2d),
    radius: wp.array2d(dtype=wp.float64),
    turn: wp.array2d(dtype=wp.float64),
    out: wp.array(dtype=wp.int32),
):
    # Chains of `chain` edges: non-neighbouring chains are tested edge by edge only where their
    # bounding circles overlap; neighbouring chains only when their total absolute turning reaches
    # pi (below it the pair is monotone in some direction, hence simple).
    b = wp.tid()
    m = pts.shape[1]
    g_n = (m + chain - 1) // chain
    for g in range(g_n):
        e0 = g * chain
        e1 = wp.min(e0 + chain, m)
        a = pts[b, e0]
        z = pts[b, e1 % m]
        c = wp.float64(0.5) * (a + z)
        r = wp.float64(0.0)
        tsum = wp.float64(0.0)
        for k in range(e0, e1 + 1):
            r = wp.max(r, wp.length(pts[b, k % m] - c))
        for k in range(e0, e1):
            ep = pts[b, k % m] - pts[b, (k - 1 + m) % m]
            en = pts[b, (k + 1) % m] - pts[b, k % m]
            tsum += wp.abs(wp.atan2(ep[0] * en[1] - ep[1] * en[0], wp.dot(ep, en)))
        centre[b, g] = c
        radius[b, g] = r
        turn[b, g] = tsum
    found = int(0)  # noqa: UP018
    for g1 in range(g_n):
        for g2 in range(g1 + 1, g_n):
            if found == 0:
                adjacent = g2 == g1 + 1 or (g1 == 0 and g2 == g_n - 1)
                test = int(0)  # noqa: UP018
                if adjacent:
                    if turn[b, g1] + turn[b, g2] >= wp.pi:
                        test = 1
                elif wp.length(centre[b, g1] - centre[b, g2]) <= radius[b, g1] + radius[b, g2]:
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
    out[b] = found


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
