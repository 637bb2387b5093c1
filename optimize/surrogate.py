"""The Gaussian-process surrogate and its acquisition (BoTorch), in double precision on the CPU.

The GP is a BoTorch ``SingleTaskGP`` on (z3, z4) with its inputs mapped to the unit square
(``Normalize``) and its outputs standardised (``Standardize``); hyperparameters are fitted by
maximising the exact marginal log likelihood (``fit_gpytorch_mll``, L-BFGS). New points maximise
log expected improvement over the best observed value: analytic ``LogExpectedImprovement`` for one
point, Monte-Carlo ``qLogExpectedImprovement`` (quasi-random base samples with a fixed seed) for a
batch of q points or when points are pending. Every random choice (restart points, MC samples) is
seeded, so the same data and seed give the same proposals.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import torch

DTYPE = torch.float64


def fit_surrogate(X: np.ndarray, Y: np.ndarray, bounds: np.ndarray, seed: int = 0) -> Any:
    """Fit a GP to points X (n, 2) in S and values Y (n,) float64; returns the BoTorch model.

    ``bounds`` (2, 2) ``[[z3_lo, z3_hi], [z4_lo, z4_hi]]`` set the input normalisation.
    """
    from botorch.fit import fit_gpytorch_mll
    from botorch.models import SingleTaskGP
    from botorch.models.transforms.input import Normalize
    from botorch.models.transforms.outcome import Standardize
    from gpytorch.mlls import ExactMarginalLogLikelihood

    torch.manual_seed(seed)
    train_X = torch.as_tensor(np.asarray(X, dtype=np.float64), dtype=DTYPE)
    train_Y = torch.as_tensor(np.asarray(Y, dtype=np.float64), dtype=DTYPE).reshape(-1, 1)
    tb = torch.as_tensor(np.asarray(bounds, dtype=np.float64).T, dtype=DTYPE)  # (2, d): lower row, upper row
    model = SingleTaskGP(
        train_X,
        train_Y,
        input_transform=Normalize(d=train_X.shape[-1], bounds=tb),
        outcome_transform=Standardize(m=1),
    )
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    with warnings.catch_warnings():
        # Few points and a flat objective make L-BFGS warn about its stopping rule; the fit is used anyway.
        warnings.simplefilter("ignore")
        fit_gpytorch_mll(mll)
    model.eval()
    return model


def posterior_mean(model: Any, points: np.ndarray) -> np.ndarray:
    """GP posterior mean (m,) float64 at points (m, 2) of S, in objective units."""
    return posterior_mean_std(model, points)[0]


def posterior_mean_std(model: Any, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """GP posterior mean and standard deviation (m,) float64 at points (m, 2) of S, in objective
    units (the std of the latent function, without observation noise)."""
    with torch.no_grad():
        post = model.posterior(torch.as_tensor(np.asarray(points, dtype=np.float64), dtype=DTYPE))
        mean = post.mean.reshape(-1).cpu().numpy().astype(np.float64)
        std = post.variance.clamp_min(0.0).sqrt().reshape(-1).cpu().numpy().astype(np.float64)
    return mean, std


def propose(
    model: Any,
    best_f: float,
    bounds: np.ndarray,
    q: int,
    seed: int,
    pending: np.ndarray | None = None,
    num_restarts: int = 8,
    raw_samples: int = 256,
    mc_samples: int = 128,
) -> np.ndarray:
    """The q points (q, 2) float64 that maximise log expected improvement over ``best_f``.

    ``pending`` (p, 2): points the acquisition must treat as already being evaluated, so it does not
    propose them (or points right next to them) again: used for points whose decode failed.
    """
    from botorch.acquisition import LogExpectedImprovement, qLogExpectedImprovement
    from botorch.optim import optimize_acqf
    from botorch.sampling import SobolQMCNormalSampler

    torch.manual_seed(seed)
    tb = torch.as_tensor(np.asarray(bounds, dtype=np.float64).T, dtype=DTYPE)
    X_pending = None
    if pending is not None and len(pending):
        X_pending = torch.as_tensor(np.asarray(pending, dtype=np.float64), dtype=DTYPE)
    if q == 1 and X_pending is None:
        acq = LogExpectedImprovement(model, best_f=float(best_f))
    else:
        sampler = SobolQMCNormalSampler(sample_shape=torch.Size([mc_samples]), seed=seed)
        acq = qLogExpectedImprovement(model, best_f=float(best_f), sampler=sampler, X_pending=X_pending)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cand, _ = optimize_acqf(
            acq,
            bounds=tb,
            q=q,
            num_restarts=num_restarts,
            raw_samples=raw_samples,
            options={"seed": seed, "batch_limit": num_restarts, "maxiter": 200},
        )
    return cand.detach().cpu().numpy().reshape(q, -1).astype(np.float64)
