"""Where finished evaluations live, so a killed run resumes without re-simulating them.

Evaluations go to the project's results store (`warpgrain.sweep.store.ResultStore`, kind
``optimize``: SQLite, one atomic insert per finished evaluation, one writer at a time). A result's
key is ``ResultKey(shape_id, seed, config_hash)`` with

- ``shape_id`` = ``"S(z3,z4)"``, the point rounded to `Z_DECIMALS` decimals (so round-off in how a
  point was computed never misses a stored result),
- ``seed`` = the pluviation seed (0 for stand-in evaluators),
- ``config_hash`` = `config_hash` of the evaluator's other settings (n, preset, box, VAE weights).

So any run (search or grid, any objective, any output folder sharing the store) reuses a result
whenever it asks for the same simulation.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from warpgrain.sweep.store import ResultKey, ResultStore, config_hash

STORE_KIND = "optimize"
"""The store kind of optimiser evaluations (a sweep's store is refused, and vice versa)."""
Z_DECIMALS = 10
"""Decimals of z kept in keys."""


def split_config(evaluator_config: dict[str, Any]) -> tuple[int, dict[str, Any]]:
    """(seed, the rest) of an evaluator config: the seed is a column of the key, the rest is hashed."""
    rest = dict(evaluator_config)
    seed = int(rest.pop("seed", 0))
    return seed, rest


def shape_id(z: np.ndarray) -> str:
    """The store's shape id of the point z (2,) of S."""
    z3, z4 = (round(float(v), Z_DECIMALS) + 0.0 for v in z)  # + 0.0 turns -0.0 into 0.0
    return f"S({z3:+.{Z_DECIMALS}f},{z4:+.{Z_DECIMALS}f})"


def evaluation_key(evaluator_config: dict[str, Any], z: np.ndarray) -> ResultKey:
    """Store key of the evaluation of z (2,) by an evaluator with this config."""
    seed, rest = split_config(evaluator_config)
    return ResultKey(shape_id(z), seed, config_hash(rest))


def open_store(path: str | os.PathLike[str], readonly: bool = False) -> ResultStore:
    """The optimiser's results store at ``path`` (an SQLite file, created if missing)."""
    os.makedirs(os.path.dirname(os.path.abspath(os.fspath(path))), exist_ok=True)
    return ResultStore(os.fspath(path), kind=STORE_KIND, readonly=readonly)
