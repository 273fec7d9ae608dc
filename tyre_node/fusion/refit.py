"""Physics first, network second: the Magic Formula refit the fusion's residual network sits on.

The plants the fusion meets differ from the node's tyre by MF scaling factors or are another tyre.
A network extrapolates poorly in slip (measured on the generalisation suite: with the longitudinal
family left out, fused Fx was 1.54x the best single model on the different-tyre plant), while a
refit of the Magic Formula's own factors carries to slips and manoeuvres it was not fitted on,
because it is the tyre's equations. So `tyre train` first refits the MF on the training bags
(issue 15's `tyre fit`: `fit.solve.fit`, a preset such as `scaling`, a bounded subsample, and the
fit's identifiability rules, which hold unexcited or unidentified names at the base value unless the
data put a name far from it: `fit/uncertainty.py`, "The base rejected"), and the
network then learns the residual on top of the refit MF (`docs/FUSION.md`, "Physics first").

The refit MF is evaluated at the relaxed slip angle alpha' the node's wheel evaluator carries, and at
the slip ratio the checkpoint names (`refit_kappa`, REFIT_KAPPA_CHOICES; `tyre train --refit-kappa`):
the relaxed kappa' (the default since 2026-12-18) or the kinematic kappa (every checkpoint before the
entry existed; with `pacejka.transient: true` the relaxed one). The relaxation is the node's
(`physics.wheel`, `transient.relaxation`), with the base tyre's relaxation lengths. The kinematic kappa
was chosen when, on the plant of then, the MF at the relaxed slips was 3x worse in braking Fx (289 N
against 92 N), and the relaxed alpha' took the pooled fused / best single Fy from 0.41-1.40 to 0.37-0.47
(docs/FUSION.md, "Physics first"). Measured again on the medium suite (2026-12-18, docs/FUSION.md, "The
node's slip relaxation against the plant's"): with `transient.relaxation: nonlinear` (chord length,
low-speed fade, inputs ramped between samples) and the refit MF at kappa', the fold-channels missing the
goal went 26 -> 14 (seed 0) and 12 -> 7 (seed 1), pooled fused / best single Fx 1.007 -> 0.377 and
0.567 -> 0.387 on the scaling plant at seed 0; with the linear relaxation the refit at kappa' helped at
seed 0 only (26 -> 18, 12 -> 14). Both are the defaults since the fit stopped holding a value for a
correlation alone (`fit/uncertainty.py`: that rule had held PEY1 on a different tyre under the non-linear
relaxation, held-out Fy 238 N against the base's 298 N). `tyre fit` fits only near-steady rows, where
all agree. The node's `force/pacejka` output stays the
base .tir: it is the "best single" baseline, and the value the fusion falls back to (unknown road
friction, unmeasured channels).

The checkpoint carries the fitted values as a name -> value map in its header metadata
(`checkpoint.py`, `mf_refit`), so the file's sha256 pins them; `refit_mf` builds the refit model
from the base tyre and that map, in the trainer and in the node alike.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from tyre_node.contract import FORCE_CHANNELS
from tyre_node.fusion.checkpoint import CHOICES as CHECKPOINT_CHOICES
from tyre_node.fusion.dataset import SampleSet

# What `tyre train --refit` fits by default: the scaling factors (recover a plant's factors within 2 %,
# test_fit_recovery) and the force shifts PHX1 PVX1 PHY1 PVY1 (`fit/params.py` PRESETS["shifts"]: recover the
# different tyre's within 15 % and stay at zero on a scaling plant, test_refit_shifts) on at most REFIT_SAMPLES
# rows per stage, one pass (the relaxed slips are the base tyre's, as the node carries them, so a second
# replay would change nothing the node serves). The shifts were measured on the medium suite (docs/FUSION.md,
# "The force shifts in the refit"): fold-channels not met 5 -> 2, 4 -> 0 and 5 -> 2 at seeds 0, 1 and 2, the scaling
# plants unchanged; `scaling` alone, the default before, stays a choice.
# `scaling+pure` was measured on the medium suite (docs/FUSION.md, "The refit preset on the suite"): it
# helps the other tyre on every fold but costs the scaling plants' Fy where a family is left out (pooled
# up to 0.06 -> 0.30 of the best single) and takes 1-4 min a fold, so it is not the default.
DEFAULT_REFIT = "scaling+shifts"
REFIT_CHOICES = ("none", "scaling", "scaling+shifts", "pure", "scaling+pure")
REFIT_SAMPLES = 20_000
REFIT_OUTPUTS: tuple[str, ...] = FORCE_CHANNELS
# The slip ratio the refit MF is evaluated at (the checkpoint's `refit_kappa`): the state's kinematic kappa,
# or the relaxed kappa' the node's wheel evaluator carries (module docstring).
REFIT_KAPPA_CHOICES = CHECKPOINT_CHOICES["refit_kappa"]
DEFAULT_REFIT_KAPPA = "relaxed"


def relaxed_kappa(refit_kappa: str, model: Any) -> bool:
    """Whether the refit MF is evaluated at the relaxed kappa': the checkpoint says so, or the node
    evaluates its own MF there (`pacejka.transient: true`)."""
    if refit_kappa not in REFIT_KAPPA_CHOICES:
        raise ValueError(f"refit_kappa must be one of {REFIT_KAPPA_CHOICES}, got {refit_kappa!r}")
    return refit_kappa == "relaxed" or bool(getattr(model, "pacejka_transient", False))


@dataclass
class RefitOutcome:
    """The fitted values (name -> value; empty: the base MF), what was held, with why, and `sigma`:
    for each name held because the training data do not excite it, its one standard uncertainty as a
    signed offset from the base value (`unexcited_sigma`; the fused sigma's parameter term,
    `uncertainty.py`)."""
    values: dict[str, float]
    held: dict[str, str]
    note: str = ""
    seconds: float = 0.0
    sigma: dict[str, float] = dataclasses.field(default_factory=dict)

    def summary(self) -> str:
        """One line for people: how many values were fitted, which were held and why, and the sigma term."""
        if not self.values:
            return "MF refit: none (the network sits on the base MF)"
        held = ", ".join(f"{name} ({why})" for name, why in self.held.items()) or "none"
        sigma = ", ".join(f"{name} {offset:+.3g}" for name, offset in self.sigma.items())
        return (f"MF refit: {len(self.values)} values fitted; held at base: {held}"
                + (f"; in the fused sigma's parameter term: {sigma}" if sigma else ""))

    def as_json(self) -> dict[str, Any]:
        return {"values": dict(self.values), "held": dict(self.held), "sigma": dict(self.sigma), "note": self.note,
                "seconds": round(self.seconds, 2)}


def refit_mf(tyre: Any, values: Mapping[str, float], use_mode: int = 111) -> Any:
    """The MagicFormula of `tyre` with `values` in place of its parameters (the base MF for none).
    Raises ValueError for a name the tyre does not have."""
    from tyre_node.physics.mf import MagicFormula

    try:
        tp = tyre.with_overrides(**dict(values)) if values else tyre
    except KeyError as err:
        raise ValueError(f"the refit names a parameter {tyre.name} does not have: {err}") from None
    return MagicFormula(tp, use_mode=use_mode)


def refit_forces(mf: Any, op: Mapping[str, np.ndarray], relaxed: np.ndarray, transient: bool) -> np.ndarray:
    """(N, 3) Fx, Fy, Mz of the refit MF at the relaxed slip angle and the kinematic slip ratio (the
    relaxed one if `transient`), module docstring (the batch path; the node's per-state path is
    `inference.LearnedFusion._features`, the same inputs through the compiled point kernel)."""
    rel = np.asarray(relaxed, float).reshape(-1, 2)
    kappa, alpha = (rel[:, 0] if transient else op["kappa"]), rel[:, 1]
    r = mf.evaluate(op["Fz"], kappa, alpha, op["gamma"], op["phit"], op["Vx"], op["P"], None,
                    op["road_friction"], outputs=REFIT_OUTPUTS)
    return np.stack([np.asarray(getattr(r, c), float) for c in REFIT_OUTPUTS], axis=1).reshape(-1, 3)


def fit_refit(samples: SampleSet, model: Any, preset: str, seed: int = 0, unmeasured: Sequence[str] = (),
              progress: bool = False, max_samples: int = REFIT_SAMPLES) -> RefitOutcome:
    """Refit the node's MF (`model.mf`) on the training `samples` with the `tyre fit` machinery.

    A stage whose channels the reference does not measure is left out (its names stay at base), and
    such a channel's reference is replaced by the base MF's own value so that the fit's checks (no NaN,
    no all-zero channel) hold for what it does fit. Data the fit cannot use (too few steady rows)
    give no refit, said in `note`: the network then sits on the base MF, as before."""
    import time

    from tyre_node.fit.data import FitDataError, fit_data
    from tyre_node.fit.params import STAGES, resolve
    from tyre_node.fit.solve import FitConfig, fit

    start = time.perf_counter()
    if preset == "none":
        return RefitOutcome({}, {}, "no refit asked for (--refit none)")
    chosen, _ = resolve(preset, model.mf)
    skipped = {s.name for s in STAGES if set(s.channels) & set(unmeasured)}
    chosen = [p for p in chosen if p.stage not in skipped]
    if unmeasured:
        samples = _with_mf_reference(samples, model, unmeasured)
    try:
        data = fit_data(samples, "training")
    except FitDataError as err:
        return RefitOutcome({}, {}, f"no refit: {err}", time.perf_counter() - start)
    config = FitConfig(max_samples=max_samples, seed=seed, passes=1, progress=progress)
    outcome = fit(data, model.mf, model, chosen, config)
    held = {p.name: p.status for p in outcome.parameters if not p.fitted}
    note = "" if outcome.converged else "a refit stage did not converge; its values are kept as fitted"
    if skipped:
        note = (note + "; " if note else "") + f"stages without a measured reference left at base: {sorted(skipped)}"
    sigma = unexcited_sigma(outcome.parameters) if outcome.values else {}
    return RefitOutcome(dict(outcome.values), held, note, time.perf_counter() - start, sigma)


def unexcited_sigma(parameters: Sequence[Any]) -> dict[str, float]:
    """name -> signed offset from the base of one standard uncertainty, for each value held as "not
    excited": sqrt((estimate - base)^2 + std^2), with the estimate and std of the fit that held it, in the
    estimate's direction, kept within the name's bounds. The root-mean-square error of serving the base
    when the truth is N(estimate, std^2); the data excite the name too little to fit it, but where they
    do not go (a combined slip no training bag had) the name decides the force (`uncertainty.py`)."""
    from tyre_node.fit.params import bounds_of

    out = {}
    for p in parameters:
        if p.status != "not excited" or not (math.isfinite(p.estimate) and math.isfinite(p.std)):
            continue
        width = math.hypot(p.estimate - p.base, p.std)
        low, high = bounds_of(p.name, p.base)
        value = min(max(p.base + math.copysign(width, p.estimate - p.base), low), high)
        if value != p.base:
            out[p.name] = value - p.base
    return out


def _with_mf_reference(samples: SampleSet, model: Any, unmeasured: Sequence[str]) -> SampleSet:
    """The samples with each unmeasured channel's reference replaced by the base MF's value there."""
    reference = np.array(samples.reference, float)
    base = refit_forces(model.mf, samples.op, samples.relaxed, transient=True)  # where `tyre fit` evaluates
    for ch in unmeasured:
        reference[:, (0, 1, 5)[REFIT_OUTPUTS.index(ch)]] = base[:, REFIT_OUTPUTS.index(ch)]
    return dataclasses.replace(samples, reference=reference)
