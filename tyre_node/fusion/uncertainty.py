"""The fused force's standard deviation: ensemble spread, calibrated post hoc on validation data.

Per wrench component c (Fx, Fy, Fz, Mx, My, Mz) the published standard deviation is

    sigma_c(x) = sqrt(a_c^2 * var_k F_c,k(x) + b_c^2)

with var_k the (population) variance of the K ensemble members' forces at this input (zero for Fz,
Mx and My, which the fusion passes through from the Magic Formula) and (a_c, b_c) fitted once,
after training, on the early-stopping split (whole time blocks the weights never trained on), in
two steps:

1. the shape: maximum Gaussian likelihood of the fused force's residual r against the reference,
       minimise  sum_i log sigma_c(x_i)^2 + r_i^2 / sigma_c(x_i)^2 ;
2. the level: both scaled by one factor so that +-2 sigma holds the conformal quantile of the
   normalised residuals |r_i| / sigma_c(x_i) (split conformal prediction, Vovk et al. 2005; Lei et
   al. 2018): ceil((n + 1) 0.9545) / n of them lie inside. The residuals are heavy-tailed (a
   transient is a burst of large errors), so the likelihood alone sets sigma near the RMS residual,
   and +-2 RMS then holds more than 95 % of a heavy-tailed distribution (measured on the default
   bags: 98.9 % held-out coverage for Fx with step 1 alone).

Why this form. The ensemble spread (Lakshminarayanan et al. 2017, "Simple and scalable predictive
uncertainty estimation using deep ensembles") measures where the members disagree: far from the
training data, in transients the features do not pin down. A deep ensemble is known to be
over-confident in absolute terms, so its variance is rescaled by a_c (temperature / variance
scaling on a validation split, Kuleshov et al. 2018; Laves et al. 2020). The spread alone cannot
describe what no member can learn: the reference's own sensor noise and the plant's unmodelled
scatter, which is the same at every input. That is b_c, an input-independent floor (it is what
remains for Fz, Mx and My). Two numbers per channel keep the calibration from fitting the
validation set's idiosyncrasies. The held-out coverage (the share of samples whose reference lies
within +-2 sigma; 95.4 % for a calibrated Gaussian) is the check, and the trainer reports it.

**The parameter term.** The members all sit on one refit MF, so they cannot disagree about what
it got wrong, and a name the refit held because the training data did not excite it (`refit.py`,
"not excited": e.g. LYKA, the weighting of Fy by kappa, when no training bag had combined slip) is
wrong by an unknown amount exactly where a fold's test data go and the training data did not. The
fit that held it still measured where the data pointed and how well: `refit.unexcited_sigma` gives
one standard uncertainty d_j of each such name (the checkpoint's `refit_sigma`), and

    sigma_c(x)^2 = a_c^2 var_k F_c,k(x) + b_c^2 + sum_j (F_c^MF(x; theta + d_j e_j) - F_c^MF(x; theta))^2

(first-order propagation of independent parameter errors, the finite difference over one sigma;
GUM, JCGM 100:2008, 5.1.2). Where the training data were, the name moves the force by little (that
is why it was not excited), so the term is near zero there and (a, b) are fitted without it;
where they were not, it is the size of the name's effect. Measured on the generalisation suite
(docs/FUSION.md, "The parameter term of sigma"): the other tyre's combined family left out, the
Fy coverage went 72.6 -> 90.5 %, 89.1 -> 96.4 % and 86.1 -> 91.8 % (seeds 0, 1, 2); in distribution
(the early-stopping blocks) it moved by at most 0.2 point. Only "not excited" names count: a name
held as "not identified" moves the force in distribution too, and its term there widened the
early-stopping blocks' coverage to 97 % (the network has already learnt that residual).
"""
from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

# The wrench components the learned fusion estimates, Fx, Fy and Mz, in contract.WRENCH_CHANNELS' order.
LEARNED_COMPONENTS: tuple[int, ...] = (0, 1, 5)
# The floor never goes below this (N or N*m): a noise-free reference must not give sigma = 0.
FLOOR_MIN = 1e-3
COVERAGE_SIGMAS = 2.0


def fit_calibration(variance: np.ndarray, residual: np.ndarray, iterations: int = 200) -> np.ndarray:
    """(C, 2) rows (a, b) for (N, C) member variances and (N, C) residuals (NaN rows are ignored).

    Step 1 (module docstring): maximum likelihood over log a and log b (torch's L-BFGS on two
    parameters per channel); a channel without spread (variance 0 everywhere) gets a = 0 and b = its
    RMS residual, the closed-form optimum. Step 2: the conformal level (`conformal_scale`)."""
    import torch

    variance, residual = np.asarray(variance, float), np.asarray(residual, float)
    out = np.zeros((variance.shape[1], 2))
    for c in range(variance.shape[1]):
        ok = np.isfinite(variance[:, c]) & np.isfinite(residual[:, c])
        v, r = variance[ok, c], residual[ok, c]
        rms = float(np.sqrt(np.mean(r ** 2))) if r.size else 1.0
        if r.size == 0 or not np.any(v > 0):
            b = max(rms, FLOOR_MIN)
            out[c] = (0.0, b * conformal_scale(r / b) if r.size else b)
            continue
        vt, r2 = torch.as_tensor(v, dtype=torch.float64), torch.as_tensor(r ** 2, dtype=torch.float64)
        # start: spread alone explains the residual, and half the residual is floor
        a0 = np.sqrt(np.mean(r ** 2) / max(np.mean(v), 1e-300))
        params = torch.tensor([np.log(max(a0, 1e-6)), np.log(max(rms / 2, FLOOR_MIN))], dtype=torch.float64,
                              requires_grad=True)
        optimiser = torch.optim.LBFGS([params], max_iter=iterations, line_search_fn="strong_wolfe")

        optimiser.step(functools.partial(_negative_log_likelihood, optimiser, params, vt, r2))
        a, b = np.exp(params.detach().numpy())
        b = max(float(b), FLOOR_MIN)
        scale = conformal_scale(r / np.sqrt(a * a * v + b * b))
        out[c] = (float(a) * scale, b * scale)
    return out


def _negative_log_likelihood(optimiser: "torch.optim.Optimizer", params: "torch.Tensor", variance: "torch.Tensor",
                             squared_residual: "torch.Tensor") -> "torch.Tensor":
    """The L-BFGS closure: mean Gaussian NLL (up to constants) of sigma^2 = exp(2 p0) var + exp(2 p1)."""
    import torch

    optimiser.zero_grad()
    var = torch.exp(2 * params[0]) * variance + torch.exp(2 * params[1])
    loss = (torch.log(var) + squared_residual / var).mean()
    loss.backward()
    return loss


def conformal_scale(normalised: np.ndarray, sigmas: float = COVERAGE_SIGMAS) -> float:
    """The factor on sigma that puts the split-conformal quantile of |normalised| residuals at
    +-`sigmas`: the ceil((n + 1) p)-th smallest |r| / sigma, p the Gaussian coverage of +-sigmas."""
    z = np.sort(np.abs(np.asarray(normalised, float)))
    if z.size == 0:
        return 1.0
    p = math.erf(sigmas / math.sqrt(2.0))
    rank = min(int(math.ceil((z.size + 1) * p)), z.size) - 1
    return max(float(z[rank]) / sigmas, 1e-6)


def calibrated_std(variance: np.ndarray, calibration: np.ndarray) -> np.ndarray:
    """sigma (N, C) for member variances (N, C) and the (C, 2) calibration rows (a, b)."""
    a, b = calibration[:, 0], calibration[:, 1]
    return np.sqrt(a * a * np.asarray(variance, float) + b * b)


def with_parameter_term(std: np.ndarray, parameter_variance: np.ndarray) -> np.ndarray:
    """sqrt(std^2 + the parameter variance) (module docstring, the parameter term), elementwise."""
    return np.sqrt(np.asarray(std, float) ** 2 + np.asarray(parameter_variance, float))


def coverage(residual: np.ndarray, std: np.ndarray, sigmas: float = COVERAGE_SIGMAS) -> np.ndarray:
    """Per channel, the share of samples (NaN ignored) with |residual| <= sigmas * std."""
    residual, std = np.asarray(residual, float), np.asarray(std, float)
    ok = np.isfinite(residual) & np.isfinite(std)
    inside = (np.abs(residual) <= sigmas * std) & ok
    return inside.sum(axis=0) / np.maximum(ok.sum(axis=0), 1)


# ------------------------------------------------------------------------------------------- shrinkage
SHRINK_STEPS = np.geomspace(1e-2, 1e2, 41)   # tau candidates, in units of the validation RMS spread
SHRINK_TOLERANCE = 1e-3                      # a smaller tau must cut the validation MSE by more than this share


def fit_shrinkage(mf: np.ndarray, mean: np.ndarray, variance: np.ndarray, reference: np.ndarray
                  ) -> tuple[float | None, ...]:
    """Per channel of (N, 3) arrays (the MF under the network, the members' mean, their variance, the
    reference, NaN where not measured): the prior std tau of the correction with the least validation MSE
    of  MF + w (mean - MF),  w = tau^2 / (tau^2 + var)  (`inference.LearnedFusion.shrunk`); None (no
    shrinkage) unless a finite tau beats it by SHRINK_TOLERANCE.

    Why: the network's correction is a residual on physics. Where the members disagree, their mean is an
    extrapolation, and the posterior mean of a correction with prior N(0, tau^2) given an estimate of
    variance var shrinks it towards the MF by w. It is fitted on the early-stopping split (whole 1 s
    blocks the weights never trained on). Fitted on whole held-back bags instead, it measured how far
    the correction carries to unseen manoeuvres (the suite's scaling plant with the longitudinal family
    left out, 2026-12-18: refit MF Fx RMSE 42.7 N, fused 200 N, shrunk 42.7 N), but holding bags back
    from the training cost more elsewhere (`train.train_samples`); on blocks of the training bags it
    rarely shrinks (docs/FUSION.md)."""
    out: list[float | None] = []
    for c in range(mf.shape[1]):
        ok = np.isfinite(reference[:, c])
        if not ok.any():
            out.append(None)
            continue
        p, m, v, r = mf[ok, c], mean[ok, c], variance[ok, c], reference[ok, c]
        spread = float(np.sqrt(np.mean(v)))
        candidates: list[float | None] = [None, *(float(t) for t in SHRINK_STEPS[::-1] * spread), 0.0]
        scores = [_shrunk_mse(t, p, m, v, r) for t in candidates]
        best = min(scores)
        # the least shrinkage within the tolerance of the best (candidates run from none to full)
        out.append(next(t for t, s in zip(candidates, scores, strict=True) if s <= best * (1.0 + SHRINK_TOLERANCE)))
    return tuple(out)


def _shrunk_mse(tau: float | None, mf: np.ndarray, mean: np.ndarray, variance: np.ndarray,
                reference: np.ndarray) -> float:
    """Mean squared error of MF + w (mean - MF) against the reference for one tau (None: w = 1)."""
    if tau is None:
        return float(np.mean((mean - reference) ** 2))
    w = tau * tau / (tau * tau + variance) if tau > 0.0 else np.zeros_like(variance)
    return float(np.mean((mf + w * (mean - mf) - reference) ** 2))
