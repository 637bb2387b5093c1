"""Surrogate-guided search over the VAE latent subspace S for the grain that packs best.

``python -m optimize`` runs it (see ``optimize/__main__.py``); from Python::

    from optimize import PackingEvaluator, SearchConfig, run_search
    cfg = SearchConfig(objective="phi", budget=20)
    result = run_search(PackingEvaluator(n=150, preset="fast"), cfg, "out")

Modules: `optimize.space` (S, bounds, the grid), `optimize.objective` (evaluators: the real
decode -> pluviate -> measure one and analytic stand-ins; objective values), `optimize.surrogate`
(BoTorch GP and LogEI), `optimize.search` (the loop, resume), `optimize.grid` (grid mode, Fig. 7),
`optimize.evaluate` (batches through the store and executor), `optimize.store`,
`optimize.recording` (the search's .rrd).
"""

from typing import Any

# Lazy exports: workers and `python -m optimize --help` import submodules without paying for torch.
_EXPORTS = {
    "grid_maps": "optimize.grid",
    "run_grid": "optimize.grid",
    "OBJECTIVES": "optimize.objective",
    "Evaluator": "optimize.objective",
    "FunctionEvaluator": "optimize.objective",
    "PackingEvaluator": "optimize.objective",
    "bump_function": "optimize.objective",
    "objective_value": "optimize.objective",
    "SearchConfig": "optimize.search",
    "run_search": "optimize.search",
    "S_BOUNDS": "optimize.space",
    "grid_points": "optimize.space",
    "parse_bounds": "optimize.space",
    "subspace_point": "optimize.space",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'optimize' has no attribute {name!r}")
