"""Uncertainty and identifiability of fitted values.

- **Jacobian CI**: the cluster-robust ("sandwich") covariance at the solution,
  cov = (J^T J)^-1 (sum_b g_b g_b^T) (J^T J)^-1 G/(G-1), g_b = J_b^T r_b summed over each 1 s block b
  of a bag (all wheels), G blocks (Liang & Zeger 1986; Cameron & Miller 2015). Driving-data residuals
  are not independent: a model error (e.g. the plant's transient against the node's) lasts for many
  samples and shows on every wheel at once, and the classical s^2 (J^T J)^-1 (Seber & Wild 5.1)
  would then claim a precision the data do not have. With white residuals both agree.
  95 % CI = value +- 1.96 sqrt(cov_jj + floor_j^2), with a model-resolution floor of
  `RESOLUTION` (0.5 %) of max(|value|, 10 x its typical change) as one standard error: the
  node's relaxation model differs from a real (or the simulator's) transient, and that biases
  the fit by an amount no residual statistic can see (measured on noise-free simulator bags at the
  true values: LMUY +0.09 %, LTR -0.04 %, up to 0.25 % with sensor noise on; see test_fit_recovery).
- **Excitation**: a value the data do not excite is one whose typical change (10 %) moves the
  stage's channels by less than `EXCITATION_FLOOR` of their RMS.
- **Identified**: excited, and a 95 % half-width under `IDENTIFIED_SHARE` of that typical change.
- **The base rejected**: a value whose fit lies more than `REJECTION_MARGIN` 95 % half-widths from its
  base is fitted whatever the two rules above say (a > 7.8 sigma rejection, with the resolution floor
  in sigma). Both rules judge a value in the absolute (its RMS effect against the channel's whole RMS,
  its CI against a 10 % change); data that excite a value on a few rows only can still pin it far from
  the base, and holding it there then keeps a value the data refute. Measured (the generalisation
  suite's different tyre, medium, seed 0, 2026-12-18): LXAL fitted 1.62-2.50 with 95 % CIs of
  +-0.16-0.38 on every fold (its RBX1 20 against the node's 8.3: 2.41), held as "not excited" (the lateral
  manoeuvres' small drive slip, 3.9e-4 of the Fx RMS) or "not identified"; on both scaling plants it
  fits 0.99-1.02 +-0.03-0.05, inside the CI of the base, and stays held.
  A correlation with another value is not a reason of its own to hold one: the half-width comes from
  the whole covariance, so a strong correlation already widens it, and a pair that is still pinned
  down is fitted. Pairs above `CORRELATION_LIMIT` are reported. Why, measured (test_fit_tyre's
  different tyre, `pure` preset, subsample seeds 0-3, 2026-12-18): holding the weaker of each pair
  above 0.95 gave held-out Fy 108-113 N with the linear relaxation and 103-238 N with the non-linear one
  (PEY1 held at base on 1 of 4 seeds, with another rule on 3 of 4); without that rule 67-112 N and
  107-110 N (base MF 298 N).
- **Bootstrap** over 1 s blocks (Kuensch 1989, the moving-block idea with fixed blocks): the
  percentile CI of refits on resampled blocks; `solve.fit` runs it behind `--bootstrap N`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

EXCITATION_FLOOR = 1e-3
RESOLUTION = 0.005 / 1.959963984540054   # one standard error: a 95 % half-width of 0.5 %
IDENTIFIED_SHARE = 1.0
HOPELESS_SHARE = 2.0
REJECTION_MARGIN = 2.0
CORRELATION_LIMIT = 0.95
Z95 = 1.959963984540054


@dataclass(frozen=True)
class Analysis:
    """Jacobian analysis of one stage at its solution."""

    std: np.ndarray           # (p,) standard errors (cluster-robust, with the resolution floor)
    correlation: np.ndarray   # (p, p)
    sensitivity: np.ndarray   # (p,) RMS channel change (share of channel RMS) for a typical change
    inflation: float          # median variance ratio cluster-robust / classical


def jacobian(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, typical: np.ndarray,
             r0: np.ndarray | None = None) -> np.ndarray:
    """Forward-difference Jacobian (n, p) of fun at x, step 1e-6 of max(|x|, 10 x typical change)."""
    r0 = fun(x) if r0 is None else r0
    columns = []
    for j in range(len(x)):
        h = 1e-6 * max(abs(x[j]), 10.0 * typical[j])
        step = x.copy()
        step[j] += h
        columns.append((fun(step) - r0) / h)
    return np.stack(columns, axis=1)


def analyse(J: np.ndarray, residual: np.ndarray, typical: np.ndarray, clusters: np.ndarray,
            x: np.ndarray | None = None) -> Analysis:
    """Covariance (cluster-robust), correlations and sensitivities from the Jacobian J (n_rows, p) of
    the weighted residual (n_rows,) at the solution; clusters: (n_rows,) block id of each row."""
    n, p = J.shape
    dof = max(n - p, 1)
    inverse = np.linalg.pinv(J.T @ J)
    ids, index = np.unique(clusters, return_inverse=True)
    g = np.zeros((len(ids), p))
    np.add.at(g, index, J * residual[:, None])
    groups = len(ids)
    meat = g.T @ g * (groups / max(groups - 1, 1))
    cov = inverse @ meat @ inverse
    classical = np.diag(inverse) * float(residual @ residual) / dof
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        correlation = cov / np.outer(std, std)
        ratio = np.diag(cov) / classical
    if x is not None:
        floor = RESOLUTION * np.maximum(np.abs(x), 10.0 * typical)
        std = np.sqrt(std ** 2 + floor ** 2)
    # a value with no standard error (a zero Jacobian column) correlates with nothing: 0, not +-inf
    correlation = np.nan_to_num(correlation, nan=0.0, posinf=0.0, neginf=0.0)
    np.fill_diagonal(correlation, 1.0)
    sensitivity = np.sqrt(np.mean(J ** 2, axis=0)) * typical
    finite = ratio[np.isfinite(ratio)]
    return Analysis(std, correlation, sensitivity, float(np.median(finite)) if finite.size else 1.0)


def classify(analysis: Analysis, typical: np.ndarray, offset: np.ndarray | None = None) -> list[str]:
    """Per value: "fitted", "not excited" or "not identified" (module docstring); `offset`: each
    value minus its base (None: no value is judged by how far the data put it from its base)."""
    status = ["fitted"] * len(typical)
    share = Z95 * analysis.std / typical
    rejected = rejects_base(analysis, offset) if offset is not None else np.zeros(len(typical), bool)
    for j in range(len(typical)):
        if rejected[j]:
            continue
        if analysis.sensitivity[j] < EXCITATION_FLOOR:
            status[j] = "not excited"
        elif share[j] > IDENTIFIED_SHARE:
            status[j] = "not identified"
    return status


def rejects_base(analysis: Analysis, offset: np.ndarray) -> np.ndarray:
    """(p,) bool: the fit lies more than REJECTION_MARGIN 95 % half-widths from the base."""
    return np.abs(np.asarray(offset, float)) > REJECTION_MARGIN * Z95 * analysis.std


def to_freeze(analysis: Analysis, typical: np.ndarray, offset: np.ndarray | None = None) -> list[tuple[int, str]]:
    """The values to hold at base next, with why; [] when all are identified. Every value the data
    do not excite, or whose CI is wider than `HOPELESS_SHARE` typical changes, goes at once (refitting
    after each would cost one least-squares run per name, and with 20+ coefficients per stage that is
    the whole time budget); then the loosest of the rest, one at a time (holding one often pins down
    another)."""
    status = classify(analysis, typical, offset)
    share = Z95 * analysis.std / typical
    hopeless = [(j, s) for j, s in enumerate(status)
                if s == "not excited" or (s == "not identified" and share[j] > HOPELESS_SHARE)]
    if hopeless:
        return hopeless
    loose = [j for j, s in enumerate(status) if s == "not identified"]
    if loose:
        return [(max(loose, key=lambda j: share[j]), "not identified")]
    return []


def _strong(correlation: np.ndarray) -> list[tuple[int, int]]:
    """Index pairs (i < k, row by row) with |correlation| above CORRELATION_LIMIT."""
    return [(int(i), int(k)) for i, k in np.argwhere(np.triu(np.abs(correlation) > CORRELATION_LIMIT, 1))]


def strong_pairs(correlation: np.ndarray, names: list[str]) -> list[tuple[str, str, float]]:
    """Pairs of names with |correlation| above CORRELATION_LIMIT."""
    return [(names[i], names[k], float(correlation[i, k])) for i, k in _strong(correlation)]


def block_resample(blocks: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Row indices of one block-bootstrap resample: as many blocks as there are, drawn with replacement."""
    order = np.argsort(blocks, kind="stable")
    unique, starts, counts = np.unique(blocks[order], return_index=True, return_counts=True)
    chosen = rng.integers(0, len(unique), len(unique))
    return np.concatenate([order[starts[c]:starts[c] + counts[c]] for c in chosen])
