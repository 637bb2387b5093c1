"""History entries, the best point, and the run's files (result.json, best_grain.csv), written atomically."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from optimize.objective import objective_value
from warpgrain.paths import write_text_atomic

# Fields of a stored record that are too big for every history entry (the grain polygon).
_BULKY = ("vertices",)


def write_json(path: str, obj: Any) -> None:
    """Write ``obj`` as JSON to ``path`` (strict JSON: NaN refused) through
    `warpgrain.paths.atomic_path`: never half-written, nothing left behind if it fails."""
    write_text_atomic(path, json.dumps(obj, indent=1, default=_default, allow_nan=False) + "\n")


def _default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _clean(v: Any) -> Any:
    """JSON has no NaN: non-finite floats become None."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def history_entry(
    i: int, record: dict[str, Any], cached: bool, source: str, objective: str, weight: float
) -> dict[str, Any]:
    """One line of the history: the record without bulky fields, plus ``i``, ``value``, ``source``
    (``sobol``, ``gp``, ``random`` or ``grid``) and ``cached`` (came from the store, not simulated now)."""
    entry = {k: _clean(v) for k, v in record.items() if k not in _BULKY}
    entry["i"] = i
    entry["z"] = [float(record["z"][0]), float(record["z"][1])]
    entry["value"] = objective_value(record, objective, weight)
    entry["valid"] = bool(record.get("valid", False)) and entry["value"] is not None
    entry["source"] = source
    entry["cached"] = bool(cached)
    return entry


def best_entry(history: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The valid entry with the largest value (the first one on ties), or None."""
    best = None
    for e in history:
        if e["valid"] and (best is None or e["value"] > best["value"]):
            best = e
    return best


def mean_interval(values: list[float]) -> dict[str, Any]:
    """``mean``, ``std`` (ddof 1), ``n``, ``sem`` (std / sqrt(n)), ``ci95_half`` and ``ci95``
    ([lo, hi]) of a sample: the 95 % Student-t interval of its mean, t(0.975, n - 1) * sem.

    One value: std, sem and the interval are None (one pour says nothing about its scatter);
    none: mean is None too."""
    v = np.asarray(values, dtype=np.float64)
    n = int(v.size)
    out: dict[str, Any] = {"mean": float(v.mean()) if n else None, "std": None, "n": n, "sem": None,
                           "ci95_half": None, "ci95": None}
    if n > 1:
        from scipy.stats import t as student_t

        std = 0.0 if np.ptp(v) == 0 else float(v.std(ddof=1))  # identical values: exactly 0
        sem = std / math.sqrt(n)
        half = float(student_t.ppf(0.975, n - 1)) * sem
        out.update(std=std, sem=sem, ci95_half=half, ci95=[out["mean"] - half, out["mean"] + half])
    return out


def pooled_std(groups: list[list[float]]) -> tuple[float | None, int]:
    """(std pooled over the groups with 2 or more values, its degrees of freedom sum(n_k - 1)):
    the within-group scatter when every group has the same spread (one shape per group, the pours'
    noise the same for all). None and 0 when no group has 2 values."""
    ss, dof = 0.0, 0
    for g in groups:
        if len(g) > 1:
            a = np.asarray(g, dtype=np.float64)
            ss += float(((a - a.mean()) ** 2).sum())
            dof += len(g) - 1
    return (math.sqrt(ss / dof) if dof else None), dof


def write_best_grain(path: str, record: dict[str, Any] | None) -> str | None:
    """Write the best point's grain polygon (if its record has one) as a polygon CSV; return the path."""
    if not record or not record.get("vertices"):
        return None
    from warpgrain.shape.grain import write_polygon_csv

    write_polygon_csv(path, np.asarray(record["vertices"], dtype=np.float64))
    return path
