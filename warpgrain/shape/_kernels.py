"""Compiled inner loops of the batched shape descriptors: NVIDIA Warp kernels run on the CPU.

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


def _vec2(a: np.ndarray) -> wp.array:
    return wp.array(np.ascontiguousarray(a, dtype=np.float64), dtype=wp.vec2d, device=_DEVICE)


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
