"""The relaxation lengths of the fused path's slips, fitted on the training bags: one factor per
direction on the node's sigma0 (sigma_kappa x s_kappa, sigma_alpha x s_alpha; `physics.wheel`).

Why: the fusion sees the slips the node's wheel evaluator relaxes with the node's tyre's relaxation
lengths (MF 6.1 sigma = K/C). A plant whose carcass is softer or stiffer, or whose transient is of
another form, relaxes at another rate, and neither the refit MF (evaluated at those slips) nor the
network can undo a lag it is not given. Measured on the generalisation suite (docs/FUSION.md, "A
relaxation-length scale fitted with the refit"): the different-tyre plant's own tyre met the goal on
every fold at the fitted scale (0.17-0.42 of the best single), against 0.28-0.67 at the node's sigma;
through the trainer the fold-channels missing the goal went 6 -> 5 and 6 -> 4 (seeds 0, 1).

How (`fit_relaxation_scale`): after the MF refit, on the training rows, s_alpha is chosen by the
refit MF's Fy RMSE at the slips replayed with (1, s_alpha), then s_kappa by its Fx RMSE at
(s_kappa, s_alpha), each over SCALE_GRID (a coarse log grid, then its two half-step neighbours). A
factor stays 1 unless it lowers that RMSE (the first minimum wins and 1 wins ties), and a channel the
reference does not measure keeps its factor at 1. The scale goes into the checkpoint
(`relaxation_scale`); the node carries a second slip state at it for the fused force only, so
force/pacejka and force/brush are unchanged.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from tyre_node.fusion.dataset import SampleSet, relaxed_by
from tyre_node.fusion.features import fxfymz

# 2^(k/4) for k = -4..10: 0.5 to 5.7 (the different tyre's sigma_kappa is 4.2x the node's)
SCALE_GRID: tuple[float, ...] = tuple(2.0 ** (k / 4) for k in range(-4, 11))
HALF_STEP = 2.0 ** (1 / 8)
SCALE_CHOICES = ("fit", "none")
DEFAULT_SCALE = "fit"
UNIT = (1.0, 1.0)


@dataclass(frozen=True)
class ScaleOutcome:
    """The fitted (s_kappa, s_alpha) and the training RMSE of the refit MF before and after, per channel."""
    scale: tuple[float, float]
    rmse: dict[str, tuple[float, float]]   # "Fx" / "Fy": (at (1, 1), at the scale), N
    replays: int

    def summary(self) -> str:
        """One line for people: the scale and what it did to the training RMSE."""
        changes = ", ".join(f"{ch} {a:.1f} -> {b:.1f} N" for ch, (a, b) in self.rmse.items())
        return (f"relaxation scale of the fused path's slips: s_kappa {self.scale[0]:.3f}, s_alpha {self.scale[1]:.3f} "
                f"(refit MF training RMSE {changes})")

    def as_json(self) -> dict[str, Any]:
        return {"scale": list(self.scale), "replays": self.replays,
                "train_rmse": {ch: {"unit": round(a, 3), "fitted": round(b, 3)} for ch, (a, b) in self.rmse.items()}}


def fit_relaxation_scale(samples: SampleSet, model: Any, mf: Any, transient: bool,
                         unmeasured: Sequence[str] = ()) -> ScaleOutcome:
    """(s_kappa, s_alpha) for the fused path's slips, chosen on `samples` (the training rows) by `mf`'s
    (the refit MF's) Fx and Fy RMSE at the relaxed slips (module docstring). `transient`: the MF is
    evaluated at the relaxed kappa' (`refit.relaxed_kappa`), else at the kinematic kappa."""
    from tyre_node.fusion.refit import refit_forces

    reference = fxfymz(samples.reference)
    cache: dict[tuple[float, float], np.ndarray] = {}

    def rmse(scale: tuple[float, float], channel: int) -> float:
        if scale not in cache:
            cache[scale] = refit_forces(mf, samples.op, relaxed_by(samples, scaled(model, scale)), transient)
        error = cache[scale][:, channel] - reference[:, channel]
        return float(np.sqrt(np.nanmean(error * error)))

    s_alpha = 1.0 if "Fy" in unmeasured else _best(lambda s: rmse((1.0, s), 1))
    s_kappa = 1.0 if "Fx" in unmeasured else _best(lambda s: rmse((s, s_alpha), 0))
    scale = (s_kappa, s_alpha)
    measured = [(ch, i) for ch, i in (("Fx", 0), ("Fy", 1)) if ch not in unmeasured]
    return ScaleOutcome(scale, {ch: (rmse(UNIT, i), rmse(scale, i)) for ch, i in measured}, len(cache))


def _best(error: Callable[[float], float]) -> float:
    """The factor of least `error` over SCALE_GRID, refined by a half step either side; 1 unless lower."""
    def key(s: float) -> tuple[float, float]:
        return error(s), abs(math.log(s))
    coarse = min(SCALE_GRID, key=key)
    return min((coarse / HALF_STEP, coarse, coarse * HALF_STEP, 1.0), key=key)


def scaled(model: Any, scale: tuple[float, float]) -> Any:
    """The wheel model with its relaxation lengths scaled by `scale`."""
    return dataclasses.replace(model, relaxation_scale=scale)
