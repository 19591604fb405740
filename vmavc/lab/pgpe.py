"""PGPE's gradient estimate with the optimal scalar and the optimal vector baseline.

Policy gradients with parameter-based exploration (Sehnke et al., 2010) search over a
Gaussian over the controller's parameters, theta ~ N(mu, diag(sigma^2)), rho = (mu, sigma).
For a sample theta = mu + eps the log-likelihood's gradient (the score) is::

    d/dmu_i    log p(theta | rho) = eps_i / sigma_i^2
    d/dsigma_i log p(theta | rho) = (eps_i^2 - sigma_i^2) / sigma_i^3

and from N samples with returns R_n the likelihood-ratio estimate of dJ/drho is
``g = 1/N sum_n s_n (R_n - b)``. The baseline b changes the variance, not the mean:

- ``none``: b = 0.
- ``scalar``: the optimal scalar baseline (Zhao et al., 2012; eq. 13 of the vector-baseline
  paper), ``b* = E[R ||s||^2] / E[||s||^2]``: one number for all dimensions of rho.
- ``vector``: the optimal vector baseline (eq. 18 of the vector-baseline paper), one per
  dimension j of rho, ``c_j = E[s_j^2 R] / E[s_j^2]``: each c_j minimises Var[g_j] on its
  own (eqs. 22-24), so the total variance is at most the scalar baseline's (eq. 16).

The expectations are the sample averages of the same N samples. ``symmetric`` sampling
(Sehnke et al.) draws pairs theta = mu +- eps: the mu part is ``eps / sigma^2 (R+ - R-) / 2``
(a baseline cancels in the difference), the sigma part uses the pair's mean return
``(R+ + R-) / 2`` with the baseline computed over pairs from the sigma scores alone.
"""

from __future__ import annotations

import torch

from vmavc.errors import VmavcError

BASELINES = ("none", "scalar", "vector")


def scores(eps: torch.Tensor, sigma: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """eps (N, D) = theta - mu, sigma (D,) -> the scores (N, D) with respect to mu and sigma."""
    return eps / sigma**2, (eps**2 - sigma**2) / sigma**3


def baseline(s: torch.Tensor, R: torch.Tensor, kind: str) -> torch.Tensor:
    """The baseline for scores ``s`` (N, D) and returns ``R`` (N,): shape (D,) for every kind
    (``scalar``: one value repeated)."""
    if kind == "none":
        return torch.zeros(s.shape[1], dtype=s.dtype)
    s2 = s**2
    if kind == "scalar":
        norm = s2.sum(1)  # ||s_n||^2
        return ((R * norm).sum() / norm.sum().clamp_min(1e-30)).expand(s.shape[1]).clone()
    if kind == "vector":
        return (s2 * R[:, None]).sum(0) / s2.sum(0).clamp_min(1e-30)
    raise VmavcError(f"unknown PGPE baseline {kind!r}; choose one of: {', '.join(BASELINES)}")


def per_sample_terms(s: torch.Tensor, R: torch.Tensor, kind: str) -> torch.Tensor:
    """s_n (R_n - b) for every sample (N, D); the gradient estimate is their mean."""
    return s * (R[:, None] - baseline(s, R, kind)[None, :])


def gradient(eps: torch.Tensor, sigma: torch.Tensor, R: torch.Tensor, kind: str = "vector",
             symmetric: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """The PGPE estimate of (dJ/dmu, dJ/dsigma), each (D,).

    Plain sampling: ``eps`` (N, D), ``R`` (N,) the returns of theta_n = mu + eps_n; the baseline
    is computed over the concatenated (mu, sigma) scores (the scalar one over both parts
    together, as in ``||grad_rho log p||^2``).
    Symmetric sampling: ``eps`` (P, D) and ``R`` (P, 2) the returns of mu + eps_p and mu - eps_p."""
    if kind not in BASELINES:
        raise VmavcError(f"unknown PGPE baseline {kind!r}; choose one of: {', '.join(BASELINES)}")
    s_mu, s_sigma = scores(eps, sigma)
    if symmetric:
        if R.dim() != 2 or R.shape[1] != 2 or len(R) != len(eps):
            raise VmavcError(f"symmetric PGPE needs returns of shape ({len(eps)}, 2), got {tuple(R.shape)}")
        g_mu = (s_mu * ((R[:, 0] - R[:, 1]) / 2)[:, None]).mean(0)
        g_sigma = per_sample_terms(s_sigma, R.mean(1), kind).mean(0)
        return g_mu, g_sigma
    if R.shape != (len(eps),):
        raise VmavcError(f"PGPE needs one return per sample, shape ({len(eps)},), got {tuple(R.shape)}")
    g = per_sample_terms(torch.cat([s_mu, s_sigma], 1), R, kind).mean(0)
    return g[: eps.shape[1]], g[eps.shape[1]:]
