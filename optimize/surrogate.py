"""The Gaussian-process surrogate and its acquisition (BoTorch), in double precision on the CPU.

The GP is a BoTorch ``SingleTaskGP`` on (z3, z4) with its inputs mapped to the unit square
(``Normalize``) and its outputs standardised (``Standardize``); hyperparameters are fitted by
maximising the exact marginal log likelihood (``fit_gpytorch_mll``, L-BFGS).

Noise (issue 16): a pour is a noisy measurement of its shape's phi (another seed, another packing;
at 150 grains the scatter is comparable to the differences between shapes). The GP's Gaussian
likelihood learns one noise variance for all pours from the data, replicated points included (the
search re-pours a new incumbent with a fresh seed, so two pours of one shape pin the noise down).
BoTorch's default noise prior (log-normal, median noise std 0.14 of the data's spread, scale 1)
says the noise is small, which a small pour is not, and it biased the fitted noise low (-25 % on a
stand-in with known noise); the prior here is flat (maximum likelihood), with BoTorch's floor of
1e-4 on the standardised variance so a noise-free stand-in still fits. `noise_std` reads the fitted
level back in objective units; ``noise_var`` given to `fit_surrogate` fixes it instead (a
measured pour-to-pour variance).

New points maximise log *noisy* expected improvement (``qLogNoisyExpectedImprovement``): the
improvement is counted over the GP's belief about the evaluated points, not over the single
luckiest pour (with noisy data, expected improvement over the best observed value chases a lucky
pour). It is Monte-Carlo (quasi-random base samples with a fixed seed) for any q; points whose
decode failed are passed as pending. Every random choice (restart points, MC samples, baseline
pruning) is seeded and the search runs torch on one thread, so the same data and seed give the
same proposals.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import torch

DTYPE = torch.float64


MIN_NOISE_VAR = 1e-4
"""Floor of the learned noise variance in standardised units (BoTorch's ``MIN_INFERRED_NOISE_LEVEL``):
a noise-free stand-in fits with noise std 1 % of its data's spread."""


def fit_surrogate(
    X: np.ndarray, Y: np.ndarray, bounds: np.ndarray, seed: int = 0, noise_var: float | None = None
) -> Any:
    """Fit a GP to points X (n, 2) in S and values Y (n,) float64; returns the BoTorch model.

    ``bounds`` (2, 2) ``[[z3_lo, z3_hi], [z4_lo, z4_hi]]`` set the input normalisation. X may
    hold the same point more than once (repeated pours). ``noise_var``: the observation noise
    variance in objective units squared, fixed; None (default) learns it (flat prior, see the
    module docstring).
    """
    from botorch.fit import fit_gpytorch_mll
    from botorch.models import SingleTaskGP
    from botorch.models.transforms.input import Normalize
    from botorch.models.transforms.outcome import Standardize
    from gpytorch.constraints import GreaterThan
    from gpytorch.likelihoods import GaussianLikelihood
    from gpytorch.mlls import ExactMarginalLogLikelihood

    torch.manual_seed(seed)
    train_X = torch.as_tensor(np.asarray(X, dtype=np.float64), dtype=DTYPE)
    train_Y = torch.as_tensor(np.asarray(Y, dtype=np.float64), dtype=DTYPE).reshape(-1, 1)
    tb = torch.as_tensor(np.asarray(bounds, dtype=np.float64).T, dtype=DTYPE)  # (2, d): lower row, upper row
    kwargs: dict[str, Any] = {}
    if noise_var is not None:
        kwargs["train_Yvar"] = torch.full_like(train_Y, float(noise_var))
    else:
        kwargs["likelihood"] = GaussianLikelihood(noise_constraint=GreaterThan(MIN_NOISE_VAR))
    model = SingleTaskGP(
        train_X,
        train_Y,
        input_transform=Normalize(d=train_X.shape[-1], bounds=tb),
        outcome_transform=Standardize(m=1),
        **kwargs,
    )
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    with warnings.catch_warnings():
        # Few points and a flat objective make L-BFGS warn about its stopping rule; the fit is used anyway.
        warnings.simplefilter("ignore")
        fit_gpytorch_mll(mll)
    model.eval()
    return model


def noise_std(model: Any) -> float:
    """The GP's observation noise std in objective units (learned or fixed; the mean over points).

    The likelihood holds it in the standardised units the GP is fitted in; ``Standardize``'s
    scale brings it back."""
    noise = float(model.likelihood.noise.detach().reshape(-1).mean().item())
    tf = getattr(model, "outcome_transform", None)
    scale = float(tf.stdvs.reshape(-1)[0].item()) if tf is not None else 1.0
    return float(np.sqrt(max(noise, 0.0))) * scale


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
    X_baseline: np.ndarray,
    bounds: np.ndarray,
    q: int,
    seed: int,
    pending: np.ndarray | None = None,
    num_restarts: int = 8,
    raw_samples: int = 256,
    mc_samples: int = 128,
) -> np.ndarray:
    """The q points (q, 2) float64 that maximise log noisy expected improvement.

    ``X_baseline`` (n, 2): the points evaluated so far (the improvement is over the GP's belief at
    them). ``pending`` (p, 2): points the acquisition must treat as already being evaluated, so it
    does not propose them (or points right next to them) again: used for points whose decode failed.
    """
    from botorch.acquisition import qLogNoisyExpectedImprovement
    from botorch.optim import optimize_acqf
    from botorch.sampling import SobolQMCNormalSampler

    torch.manual_seed(seed)
    tb = torch.as_tensor(np.asarray(bounds, dtype=np.float64).T, dtype=DTYPE)
    X_pending = None
    if pending is not None and len(pending):
        X_pending = torch.as_tensor(np.asarray(pending, dtype=np.float64), dtype=DTYPE)
    base = torch.as_tensor(np.unique(np.asarray(X_baseline, dtype=np.float64), axis=0), dtype=DTYPE)
    sampler = SobolQMCNormalSampler(sample_shape=torch.Size([mc_samples]), seed=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        acq = qLogNoisyExpectedImprovement(
            model, X_baseline=base, sampler=sampler, X_pending=X_pending, prune_baseline=True
        )
        cand, _ = optimize_acqf(
            acq,
            bounds=tb,
            q=q,
            num_restarts=num_restarts,
            raw_samples=raw_samples,
            options={"seed": seed, "batch_limit": num_restarts, "maxiter": 200},
        )
    return cand.detach().cpu().numpy().reshape(q, -1).astype(np.float64)
