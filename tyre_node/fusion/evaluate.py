"""The generalisation suite (issue 16 item 5): cross-validated fusion against plants it has not seen.

It replaces one hand-picked held-out set by cross-validation on simulator bags (real MCAP, replayed
through the node's physics exactly as `tyre train` does):
- **plants** (`PLANTS`): the simulator's "real" tyre, each a different mismatch against the node's
  tyre (the default profile's PacejkaBook 205/60R15): the default scaling mismatch, the same factors
  in the opposite directions, and a different tyre altogether (a PAC2002 passenger-car file whose
  shifts PHX1, PHY1, PVY1..4, QHZ1 are non-zero: conicity, ply steer, residual torque);
- **folds**, per plant: one manoeuvre *family* left out (train on the others, test on it), and one
  *road* left out. Each bag is one (manoeuvre, road) cell of the size's grid, so each kind of
  cross-validation tests every bag exactly once;
- **metrics**, per fold and overall (the pooled held-out predictions of a plant's folds of one kind),
  per channel Fx, Fy, Mz, for pacejka, brush, linear, sigmoid, refit (the fold's refit MF alone, the
  physics the fused force sits on; compared, not a "best single" candidate) and fused: RMSE; the *excess* RMSE over
  the reference's noise floor, sqrt(max(RMSE^2 - sigma^2, 0)), sigma the plant's known sensor noise
  (a channel a fold barely excites sits at the floor and says nothing); the dissertation accuracy
  both per bag (mean over bags) and pooled (one peak over the fold), both labelled; and the ratios
  fused / best single model (excess), fused / linear and fused / sigmoid (RMSE), fused Mz / MF Mz, and
  refit / best single (excess) and fused / refit (excess): which folds the network hurts on top of the
  refit (refit alone passes, fused does not) and which the refit alone does not carry.
  The report lists where the fusion loses as well as where it wins, and where each model's error
  lives: in transient states (`transient_states`, the node's relaxation lag) or steady ones;
- **unknown road friction** (issue 16 item 3): every bag is also recorded
  without the road_friction channel (same run, same seed), and each fold is scored on the hidden copies
  of its test bags too: the network itself, and the fused force the node serves there (the MF,
  `inference.friction_fallback`). The goal there: fused <= MF on every channel. The folds train on the
  observed bags only: with `train_on_hidden` (`tyre eval --train-on-hidden`) they also train on the
  hidden copies of half their cells (a checkerboard over manoeuvre cell and road). Measured on the
  full suite's `scaling` plant (2026-12-17), that made the observed folds much worse (Fx fused / best
  single on the dry-road fold 0.82 -> 2.05, wet 0.79 -> 2.57) while the fallback serves the MF for
  hidden states anyway, so it is off by default.

The acceptance rule the report checks (issue 16): fused / best single <= 0.5 in excess RMSE for Fx
and Fy on every fold where the best single model's excess is above 2 x the noise floor, fused below
both blends, and fused Mz no worse than the MF's (unless the excess of both is below 2 x the floor:
such a fold does not excite Mz and says nothing).

`tyre eval` (cli/eval.py) runs it; `make eval` runs the "full" size. Sizes differ in the grid, the bag
length, the training budget and the simulator's integration rate (`SIZES`). The reference must be right
where it is scored (issue 16 item 4), so the full and medium sizes integrate at `CONVERGED_RATE`: the
simulator converges at second order in the step, and in braking its 100 Hz Fx is 50-120 N RMS from the
16 kHz solution at 500 Hz, 16-46 N at 1 kHz, 5-14 N at 2 kHz and 1-4 N at 4 kHz (under the plant's 25 N
noise; docs/FUSION.md, "The suite on a converged simulator"). The medium suite took 498-510 s against
347-356 s at 500 Hz (two seeds side by side on 2 cores each time). The small size, a smoke test of the
machinery, keeps 500 Hz.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from tyre_node.contract import FORCE_UNITS as UNITS
from tyre_node.contract import WRENCH_CHANNELS
from tyre_node.fusion.channels import blank_unmeasured, plan_channels
from tyre_node.fusion.dataset import SampleSet, load_bag, with_fusion_slips
from tyre_node.fusion.features import OUTPUTS, fxfymz
from tyre_node.fusion.inference import friction_fallback
from tyre_node.fusion.metrics import DISSERTATION_LABEL, channel_metrics
from tyre_node.fusion.refit import DEFAULT_REFIT, DEFAULT_REFIT_KAPPA
from tyre_node.fusion.relaxation_scale import DEFAULT_SCALE

MODELS: tuple[str, ...] = ("pacejka", "brush", "linear", "sigmoid", "refit", "fused")
# the goal's "best single" candidates; "refit" (the fold's refit MF alone, what the fused force sits on) is
# compared, not a candidate: it says whether the network helps or hurts on top of the physics
SINGLE: tuple[str, ...] = ("pacejka", "brush")
FLOOR_FACTOR = 2.0        # a fold counts for the Fx/Fy goal when the best single excess > 2 x sigma
GOAL_VS_BEST = 0.5


@dataclass(frozen=True)
class PlantCase:
    """One simulator plant: a name, what it is, and its `sim.plant.PlantConfig` keyword arguments."""
    name: str
    description: str
    tir: str | None = None                      # a file under config/tyres/, None: the node's tyre
    scaling: Mapping[str, float] | None = None  # None: the plant's default scaling

    def config(self) -> Any:
        from tyre_node.resources import package_share
        from tyre_node.sim.plant import PlantConfig

        kwargs: dict[str, Any] = {}
        if self.scaling is not None:
            kwargs["scaling"] = dict(self.scaling)
        if self.tir is not None:
            kwargs["tir_path"] = str(package_share() / "config" / "tyres" / self.tir)
        return PlantConfig(**kwargs)


PLANTS: dict[str, PlantCase] = {p.name: p for p in (
    PlantCase("scaling", "the default mismatch: LMUX 1.05, LMUY 0.93, LKX 1.10, LKY 0.88, LTR 1.15"),
    PlantCase("scaling_reversed", "the opposite directions: LMUX 0.93, LMUY 1.06, LKX 0.90, LKY 1.12, LTR 0.87",
              scaling={"LMUX": 0.93, "LMUY": 1.06, "LKX": 0.90, "LKY": 1.12, "LTR": 0.87}),
    PlantCase("other_tyre", "a different tyre: PAC2002 (audi_Pac02Tire.tir), shifts PHX1, PHY1, PVY1-4, QHZ1 != 0, "
              "no scaling", tir="audi__json__audi_Pac02Tire.tir", scaling={}),
)}


@dataclass(frozen=True)
class Cell:
    """One manoeuvre of a family, with parameter overrides."""
    maneuver: str
    params: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True)
class SuiteSize:
    """The grid (families x roads), the bag length and the training budget of one suite size."""
    name: str
    families: Mapping[str, tuple[Cell, ...]]
    roads: tuple[str, ...]
    duration: float                 # s per bag (the random manoeuvre gets 2x)
    internal_rate: float            # simulator integration rate, Hz
    epochs: int
    patience: int
    hidden: tuple[int, ...]
    plants: tuple[str, ...] = tuple(PLANTS)
    train_on_hidden: bool = False   # and train on the copies of half the training cells (module docstring)
    refit: str = DEFAULT_REFIT      # the MF refit under each fold's network (`refit.py`; "none": the base MF)
    refit_kappa: str = DEFAULT_REFIT_KAPPA  # the slip ratio that refit MF is evaluated at (`refit.REFIT_KAPPA_CHOICES`)
    relaxation: str | None = None   # the slip relaxation of the replay (`wheel.RELAXATIONS`); None: the profile's
    relaxation_scale: str = DEFAULT_SCALE   # fit the fused path's relaxation lengths per fold, or "none"


_FAMILIES_FULL: dict[str, tuple[Cell, ...]] = {
    "longitudinal": (Cell("braking"), Cell("braking", (("brake_torque", 3500.0),)), Cell("acceleration")),
    "lateral": (Cell("step_steer"), Cell("slalom"), Cell("sine_with_dwell")),
    "combined": (Cell("random"),),
}
CONVERGED_RATE = 4000.0   # Hz: the simulator's integration rate where its reference has converged (docstring)
SIZES: dict[str, SuiteSize] = {s.name: s for s in (
    SuiteSize("full", _FAMILIES_FULL, ("dry", "wet", "snow"), duration=8.0, internal_rate=CONVERGED_RATE,
              epochs=60, patience=8, hidden=(32, 32)),
    SuiteSize("medium", _FAMILIES_FULL, ("dry", "wet", "snow"), duration=4.0, internal_rate=CONVERGED_RATE,
              epochs=30, patience=6, hidden=(32, 32)),
    SuiteSize("small", {"longitudinal": (Cell("braking"),), "lateral": (Cell("step_steer"),)}, ("dry", "snow"),
              duration=2.5, internal_rate=500.0, epochs=2, patience=2, hidden=(8, 8),
              plants=("scaling", "other_tyre")),
)}


@dataclass(frozen=True)
class Bag:
    path: Path
    family: str
    road: str
    maneuver: str
    hidden: bool = False            # recorded without the road_friction channel
    cell: int = 0                   # index of the manoeuvre cell in the size's families
    road_index: int = 0             # index of the road in the size's roads


@dataclass
class FoldResult:
    """One fold: which bags it tested, the metrics per model and channel, ratios and verdicts."""
    plant: str
    kind: str                      # "family" or "road"
    left_out: str
    test_bags: list[str]
    train_bags: list[str]
    samples: int
    metrics: dict[str, dict[str, dict[str, Any]]]
    ratios: dict[str, dict[str, Any]]
    seconds: float = 0.0
    friction: str = "observed"     # "hidden": the test bags carry no road_friction (the node's default is used)
    coverage: dict[str, float] = field(default_factory=dict)  # per learned channel: share within +-2 sigma
    regimes: dict[str, dict[str, dict[str, float | None]]] = field(default_factory=dict)  # `error_by_regime`
    relaxation_scale: tuple[float, float] = (1.0, 1.0)  # the fused path's, fitted on the training bags


@dataclass
class SuiteResult:
    size: str
    seed: int
    folds: list[FoldResult]
    overall: list[FoldResult]
    noise: dict[str, dict[str, float]]
    hidden: list[FoldResult] = field(default_factory=list)   # the same folds on bags without road_friction
    command: str = ""
    seconds: float = 0.0
    train_on_hidden: bool = False   # the folds also trained on copies without road_friction


# ----------------------------------------------------------------------------------------- metrics
def excess_rmse(rmse: float, sigma: float) -> float:
    """sqrt(max(RMSE^2 - sigma^2, 0)): the error beyond the reference's own noise."""
    return math.sqrt(max(rmse * rmse - sigma * sigma, 0.0))


# A state is *transient* for a channel when its slip's relaxation lag (|kappa - kappa'| for Fx,
# |tan alpha - tan alpha'| for Fy and Mz, the node's own relaxed slips) is above this: lock, release,
# spin-up and steering steps. Measured on the medium suite (2026-12-18): 8-9 % of the states, and most
# of the refit MF's Fx squared error on the road folds, so the report splits the error there.
TRANSIENT_LAG = 0.005
REGIME_MODELS: tuple[str, ...] = ("pacejka", "refit", "fused")


def transient_states(op: Mapping[str, np.ndarray], relaxed: np.ndarray) -> np.ndarray:
    """(N, 3) bool, per channel Fx, Fy, Mz: the state is in a transient of that channel's slip."""
    kappa_lag = np.abs(np.asarray(op["kappa"], float) - relaxed[:, 0])
    alpha_lag = np.abs(np.tan(np.asarray(op["alpha"], float)) - np.tan(relaxed[:, 1]))
    return np.column_stack([kappa_lag > TRANSIENT_LAG, alpha_lag > TRANSIENT_LAG, alpha_lag > TRANSIENT_LAG])


def error_by_regime(predictions: Mapping[str, np.ndarray], reference: np.ndarray,
                    transient: np.ndarray) -> dict[str, dict[str, dict[str, float | None]]]:
    """{model: {channel: {transient_share, transient_sse_share, rmse_transient, rmse_steady}}} for
    REGIME_MODELS: where (steady or transient states) each model's squared error lives."""
    out: dict[str, dict[str, dict[str, float | None]]] = {}
    for model in (m for m in REGIME_MODELS if m in predictions):
        per: dict[str, dict[str, float | None]] = {}
        for i, ch in enumerate(OUTPUTS):
            ok = np.isfinite(reference[:, i])
            if not ok.any():
                continue
            e2 = (predictions[model][ok, i] - reference[ok, i]) ** 2
            fast = transient[ok, i]
            per[ch] = {"transient_share": float(fast.mean()),
                       "transient_sse_share": _finite(float(e2[fast].sum() / e2.sum())) if e2.sum() > 0 else None,
                       "rmse_transient": float(np.sqrt(e2[fast].mean())) if fast.any() else None,
                       "rmse_steady": float(np.sqrt(e2[~fast].mean())) if (~fast).any() else None}
        out[model] = per
    return out


def fold_metrics(predictions: Mapping[str, np.ndarray], reference: np.ndarray, bag: np.ndarray,
                 noise: Mapping[str, float]) -> dict[str, dict[str, dict[str, Any]]]:
    """{model: {channel: {rmse, excess_rmse, accuracy_pooled, accuracy_per_bag, samples}}}.

    `reference` (N, 3) Fx, Fy, Mz with NaN where unmeasured, `bag` (N,) the bag of each row."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    bags = np.unique(bag)
    for model, pred in predictions.items():
        per: dict[str, dict[str, Any]] = {}
        for i, ch in enumerate(OUTPUTS):
            pooled = channel_metrics(pred[:, i], reference[:, i])
            if pooled.samples == 0:
                per[ch] = {"rmse": None, "excess_rmse": None, "accuracy_pooled": None, "accuracy_per_bag": None,
                           "samples": 0}
                continue
            per_bag = [channel_metrics(pred[bag == b, i], reference[bag == b, i]).dissertation_accuracy_pct
                       for b in bags]
            per_bag = [a for a in per_bag if a == a]
            per[ch] = {"rmse": pooled.rmse, "excess_rmse": excess_rmse(pooled.rmse, noise[ch]),
                       "accuracy_pooled": _finite(pooled.dissertation_accuracy_pct),
                       "accuracy_per_bag": float(np.mean(per_bag)) if per_bag else None,
                       "samples": pooled.samples}
        out[model] = per
    return out


def _finite(x: float) -> float | None:
    return None if x != x else float(x)


def fold_ratios(metrics: Mapping[str, Mapping[str, Mapping[str, Any]]],
                noise: Mapping[str, float]) -> dict[str, dict[str, Any]]:
    """Per channel: the best single model (by excess RMSE) and fused / best single (excess), fused /
    linear and / sigmoid (RMSE), fused / pacejka (RMSE); whether the fold counts for the goal (best
    single excess > FLOOR_FACTOR x sigma) and whether fused passes it."""
    out: dict[str, dict[str, Any]] = {}
    for ch in OUTPUTS:
        fused = metrics["fused"][ch]
        if fused["rmse"] is None:
            out[ch] = {"unmeasured": True}
            continue
        best = min(SINGLE, key=lambda m: metrics[m][ch]["excess_rmse"])
        best_excess = metrics[best][ch]["excess_rmse"]
        r = {"best_single": best, "best_single_excess": best_excess,
             "vs_best_single": _ratio(fused["excess_rmse"], best_excess),
             "vs_linear": _ratio(fused["rmse"], metrics["linear"][ch]["rmse"]),
             "vs_sigmoid": _ratio(fused["rmse"], metrics["sigmoid"][ch]["rmse"]),
             "vs_pacejka": _ratio(fused["rmse"], metrics["pacejka"][ch]["rmse"]),
             "counts": bool(best_excess > FLOOR_FACTOR * noise[ch])}
        if "refit" in metrics:
            refit = metrics["refit"][ch]
            r["refit_vs_best_single"] = _ratio(refit["excess_rmse"], best_excess)
            r["refit_vs_pacejka"] = _ratio(refit["rmse"], metrics["pacejka"][ch]["rmse"])
            r["vs_refit"] = _ratio(fused["excess_rmse"], refit["excess_rmse"])
        # fused no worse than the MF, unless both sit at the noise floor (then the fold says nothing): the goal
        # for Mz, and for every channel under unknown road friction (item 3)
        at_floor = max(metrics["pacejka"][ch]["excess_rmse"], fused["excess_rmse"]) <= FLOOR_FACTOR * noise[ch]
        r["passes_unknown_mu"] = bool(fused["rmse"] <= metrics["pacejka"][ch]["rmse"] or at_floor)
        if ch == "Mz":
            r["counts"], r["passes"] = not at_floor, r["passes_unknown_mu"]
        else:
            r["passes"] = bool((not r["counts"] or r["vs_best_single"] <= GOAL_VS_BEST)
                               and r["vs_linear"] < 1.0 and r["vs_sigmoid"] < 1.0)
        out[ch] = r
    return out


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None:
        return None
    if b == 0:
        return 0.0 if a == 0 else math.inf
    return a / b


# ---------------------------------------------------------------------------------------- the suite
def simulate_bags(root: Path, plant: PlantCase, size: SuiteSize, seed: int,
                  progress: Callable[[str], None] | None = None) -> list[Bag]:
    """Write the plant's grid of bags (one per manoeuvre and road) under root/<plant>."""
    from tyre_node.fusion.simbags import write_sim_bag

    config = plant.config()
    # every run twice, with the same seed: as simulated, and without the road_friction channel
    variants = [(False, config, root / plant.name),
                (True, replace(config, hide_road_friction=True), root / plant.name / "hidden_friction")]
    bags = []
    k = 0
    cells = [(family, cell) for family, in_family in size.families.items() for cell in in_family]
    for c, (family, cell) in enumerate(cells):
        for r, road in enumerate(size.roads):
            k += 1
            duration = size.duration * (2.0 if cell.maneuver == "random" else 1.0)
            for hidden, cfg, folder in variants:
                path = write_sim_bag(folder, cell.maneuver, duration, seed=seed * 1000 + k, road=road, plant=cfg,
                                     internal_rate=size.internal_rate, params=dict(cell.params))
                bags.append(Bag(path, family, road, cell.maneuver, hidden, c, r))
                if progress:
                    progress(f"{plant.name}: {path.name}")
    return bags


def _noise(plant: PlantCase) -> dict[str, float]:
    std = plant.config().noise_std
    return {ch: float(std[WRENCH_CHANNELS.index(ch)]) for ch in OUTPUTS}  # std: (Fx, Fy, Fz, Mx, My, Mz)


def train_fold(samples: Sequence[SampleSet], train: np.ndarray, model: Any, constants: Any,
               train_config: Any) -> Any:
    """A LearnedFusion (in memory, as `tyre train` would save it: MF refit, then the network,
    `train.train_samples`) trained on the bags in `train` (bool per bag)."""
    from tyre_node.fusion.train import train_samples

    data = SampleSet.concat([s for s, t in zip(samples, train, strict=True) if t])
    plan = plan_channels(fxfymz(data.reference))
    config = replace(train_config, unmeasured=plan.unmeasured)
    return train_samples(data, model, constants, config).fusion


@dataclass
class Scored:
    fold: FoldResult
    predictions: dict[str, np.ndarray]
    reference: np.ndarray
    bag: np.ndarray
    transient: np.ndarray           # (N, 3) `transient_states` of the rows
    std: np.ndarray | None = None   # (N, 3) the fused sigma of Fx, Fy, Mz (observed friction only)


def score_fold(fusion: Any, samples: Sequence[SampleSet], bags: Sequence[Bag], train: np.ndarray, test: np.ndarray,
               noise: Mapping[str, float], plant: str, kind: str, left_out: str, friction: str) -> Scored:
    """Every model on the bags in `test` (bool per bag): predictions, metrics and ratios."""
    from tyre_node.fusion.train import baseline_predictions

    node_slips = SampleSet.concat([s for s, t in zip(samples, test, strict=True) if t])
    held = with_fusion_slips(node_slips, fusion.fusion_model)  # the slips its fused path sees
    predictions = baseline_predictions(held, fusion)
    predictions["refit"] = fusion.mf_forces(held.op, held.pacejka, held.relaxed)
    if friction == "hidden":  # what the node serves for a state without road_friction
        predictions["learned_unguarded"] = predictions["fused"]
        predictions["fused"] = np.array(friction_fallback(list(predictions["fused"]), list(predictions["pacejka"]),
                                                          [False] * len(held)))
    reference = blank_unmeasured(fxfymz(held.reference), fusion.unmeasured)
    metrics = fold_metrics(predictions, reference, held.bag, noise)
    names = [_bag_name(b) for b in bags]
    inside = {}
    if friction == "observed":
        std = fusion.predict_batch(held.op, held.pacejka, held.brush, held.relaxed)[1][:, [0, 1, 5]]
        inside = coverage_of(predictions["fused"], std, reference)
    transient = transient_states(held.op, node_slips.relaxed)
    fold = FoldResult(plant, kind, left_out, [n for n, t in zip(names, test, strict=True) if t],
                      [n for n, t in zip(names, train, strict=True) if t], len(held), metrics,
                      fold_ratios(metrics, noise), friction=friction, coverage=inside,
                      regimes=error_by_regime(predictions, reference, transient),
                      relaxation_scale=fusion.relaxation_scale)
    return Scored(fold, predictions, reference, held.bag, transient, std if friction == "observed" else None)


def coverage_of(fused: np.ndarray, std: np.ndarray, reference: np.ndarray) -> dict[str, float]:
    """Per channel of OUTPUTS with a reference: the share of samples within +-2 sigma of the fused force."""
    from tyre_node.fusion.uncertainty import coverage

    inside = coverage(reference - fused, std)
    return {ch: float(inside[i]) for i, ch in enumerate(OUTPUTS) if np.isfinite(reference[:, i]).any()}


def _bag_name(b: Bag) -> str:
    return f"{b.path.name} (no road_friction)" if b.hidden else b.path.name


def _pooled(scored: Sequence[Scored], bags: Sequence[Bag], noise: Mapping[str, float], plant: str, kind: str,
            friction: str) -> FoldResult:
    """The folds' held-out predictions pooled: every test bag once."""
    ref, bag = np.concatenate([x.reference for x in scored]), np.concatenate([x.bag for x in scored])
    predictions = {m: np.concatenate([x.predictions[m] for x in scored]) for m in scored[0].predictions}
    metrics = fold_metrics(predictions, ref, bag, noise)
    regimes = error_by_regime(predictions, ref, np.concatenate([x.transient for x in scored]))
    tested = [n for x in scored for n in x.fold.test_bags]
    inside = {}
    if all(x.std is not None for x in scored):
        inside = coverage_of(np.concatenate([x.predictions["fused"] for x in scored]),
                             np.concatenate([x.std for x in scored]), ref)
    return FoldResult(plant, kind, "all (pooled folds)", tested, [], len(ref), metrics, fold_ratios(metrics, noise),
                      friction=friction, coverage=inside, regimes=regimes)


def run_suite(out_dir: Path, size: SuiteSize, seed: int = 0, plants: Sequence[str] | None = None,
              progress: bool = True, log: Callable[[str], None] = print) -> SuiteResult:
    """Simulate, cross-validate and score every plant of `size`; returns the results (not yet written)."""
    from tqdm import tqdm

    from tyre_node.core.profiles import node_physics
    from tyre_node.fusion.features import TyreConstants
    from tyre_node.fusion.train import TrainConfig

    start = time.perf_counter()
    model, rules, tyre, _ = node_physics(None)
    if size.relaxation is not None and size.relaxation != model.relaxation:  # replayed (and served) with it
        model = replace(model, relaxation=size.relaxation)
    constants = TyreConstants.from_tir(tyre)
    train_config = TrainConfig(seed=seed, max_epochs=size.epochs, patience=size.patience, hidden=size.hidden,
                               progress=False, refit=size.refit, refit_kappa=size.refit_kappa,
                               relaxation_scale=size.relaxation_scale)
    chosen = list(plants or size.plants)
    folds: list[FoldResult] = []
    overall: list[FoldResult] = []
    hidden: list[FoldResult] = []
    noise_by_plant = {}
    n_folds = len(chosen) * (len(size.families) + len(size.roads))
    bar = tqdm(total=n_folds, desc="cross-validation folds", unit="fold", disable=not progress)
    for name in chosen:
        plant = PLANTS[name]
        noise = _noise(plant)
        noise_by_plant[name] = noise
        bags = simulate_bags(out_dir / "bags", plant, size, seed,
                             progress=(lambda m: bar.set_postfix_str(m[-40:])) if progress else None)
        samples = []
        for i, b in enumerate(bags):
            s, _ = load_bag(b.path, model, rules, bag_index=i, keep_unknown_friction=b.hidden)
            if s is None:
                raise RuntimeError(f"{b.path}: no state paired with a reference")
            samples.append(s)
        observed = np.array([not b.hidden for b in bags])
        # train_on_hidden: the hidden copies of half the cells, a checkerboard over (manoeuvre cell, road),
        # so every fold keeps some of each road and family
        hidden_share = np.array([size.train_on_hidden and b.hidden and (b.cell + b.road_index) % 2 == 0
                                 for b in bags])
        for kind, keys in (("family", list(size.families)), ("road", list(size.roads))):
            runs: dict[str, list[Scored]] = {"observed": [], "hidden": []}
            for key in keys:
                in_fold = np.array([(b.family if kind == "family" else b.road) == key for b in bags])
                train = ~in_fold & (observed | hidden_share)
                t0 = time.perf_counter()
                fusion = train_fold(samples, train, model, constants, train_config)
                for friction, test in (("observed", in_fold & observed), ("hidden", in_fold & ~observed)):
                    if test.any():
                        runs[friction].append(score_fold(fusion, samples, bags, train, test, noise, name, kind, key,
                                                         friction))
                runs["observed"][-1].fold.seconds = time.perf_counter() - t0
                bar.update()
                fold = runs["observed"][-1].fold
                log(f"{name} / leave {kind} {key!r} out: " + ", ".join(
                    f"{ch} fused/best {_fmt(fold.ratios[ch].get('vs_best_single'))} "
                    f"(refit {_fmt(fold.ratios[ch].get('refit_vs_best_single'))})" for ch in ("Fx", "Fy"))
                    + f", Mz fused/MF {_fmt(fold.ratios['Mz'].get('vs_pacejka'))}"
                    + "; ±2σ " + "/".join(f"{100 * c:.1f}" for c in fold.coverage.values()) + " %"
                    + "; without road_friction fused/MF " + ", ".join(
                        f"{ch} {_fmt(runs['hidden'][-1].fold.ratios[ch].get('vs_pacejka'))}" for ch in OUTPUTS))
            folds += [x.fold for x in runs["observed"]]
            overall.append(_pooled(runs["observed"], bags, noise, name, kind, "observed"))
            if runs["hidden"]:
                hidden += [x.fold for x in runs["hidden"]]
                hidden += [_pooled(runs["hidden"], bags, noise, name, kind, "hidden")]
    bar.close()
    return SuiteResult(size.name, seed, folds, overall, noise_by_plant, hidden=hidden,
                       seconds=time.perf_counter() - start, train_on_hidden=size.train_on_hidden)


def _fmt(x: float | None, digits: int = 3) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


# ----------------------------------------------------------------------------------------- report


def verdicts(result: SuiteResult) -> dict[str, list[str]]:
    """Where the fusion wins and where it loses (one line per fold and channel), and goal failures."""
    wins: list[str] = []
    losses: list[str] = []
    failures: list[str] = []
    for f in result.folds + result.overall:
        for ch in OUTPUTS:
            r = f.ratios[ch]
            if r.get("unmeasured"):
                continue
            where = f"{f.plant} / {f.kind} {f.left_out} / {ch}"
            line = (f"{where}: fused/best single ({r['best_single']}) {_fmt(r['vs_best_single'])}, "
                    f"/linear {_fmt(r['vs_linear'])}, /sigmoid {_fmt(r['vs_sigmoid'])}, /MF {_fmt(r['vs_pacejka'])}")
            lose = (r["vs_best_single"] is not None and r["vs_best_single"] > 1.0) or r["vs_pacejka"] > 1.0 \
                or r["vs_linear"] > 1.0 or r["vs_sigmoid"] > 1.0
            (losses if lose else wins).append(line)
            if not r["passes"]:
                failures.append(line)
    unknown_mu: list[str] = []
    for f in result.hidden:
        for ch in OUTPUTS:
            r = f.ratios[ch]
            if not r.get("unmeasured") and not r["passes_unknown_mu"]:
                unknown_mu.append(f"{f.plant} / {f.kind} {f.left_out} / {ch} without road_friction: "
                                  f"fused/MF {_fmt(r['vs_pacejka'])}")
    return {"wins": wins, "losses": losses, "failures": failures, "unknown_mu_failures": unknown_mu}


def _metrics_rows(f: FoldResult) -> list[str]:
    rows = []
    for ch in OUTPUTS:
        for m in MODELS:
            v = f.metrics[m][ch]
            if v["rmse"] is None:
                rows.append(f"| {f.plant} | {f.kind}: {f.left_out} | {ch} | {m} | unmeasured | | | |")
                continue
            accuracy = f"{_fmt(v['accuracy_per_bag'], 1)} | {_fmt(v['accuracy_pooled'], 1)}"
            rows.append(f"| {f.plant} | {f.kind}: {f.left_out} | {ch} | {m} | {v['rmse']:.1f} | "
                        f"{v['excess_rmse']:.1f} | {accuracy} |")
    return rows


def _ratio_rows(f: FoldResult) -> list[str]:
    rows = []
    for ch in OUTPUTS:
        r = f.ratios[ch]
        if r.get("unmeasured"):
            rows.append(f"| {f.plant} | {f.kind}: {f.left_out} | {ch} | unmeasured | | | | | | | | |")
            continue
        counts = "yes" if r["counts"] else f"no (< {FLOOR_FACTOR:g} σ)"
        refit = r.get("refit_vs_pacejka" if ch == "Mz" else "refit_vs_best_single")
        rows.append(f"| {f.plant} | {f.kind}: {f.left_out} | {ch} | {r['best_single']} "
                    f"{r['best_single_excess']:.1f} | {counts} | **{_fmt(r['vs_best_single'])}** | "
                    f"{_fmt(refit)} | {_fmt(r.get('vs_refit'))} | "
                    f"{_fmt(r['vs_linear'])} | {_fmt(r['vs_sigmoid'])} | {_fmt(r['vs_pacejka'])} | "
                    f"{'pass' if r['passes'] else '**FAIL**'} |")
    return rows


def _regime_rows(folds: Sequence[FoldResult]) -> list[str]:
    """The report's section on where the error lives: steady states against transient ones."""
    def cell(r: Mapping[str, float | None]) -> str:
        share = "—" if r["transient_sse_share"] is None else f"{100 * r['transient_sse_share']:.0f} %"
        return f"{share} | {_fmt(r['rmse_transient'], 1)} / {_fmt(r['rmse_steady'], 1)}"

    rows = ["", "## Where the error lives: transient against steady states", "",
            f"A state is transient for Fx when |κ − κ′| > {TRANSIENT_LAG:g}, for Fy and Mz when "
            f"|tan α − tan α′| > {TRANSIENT_LAG:g} (the node's own relaxed slips): lock, release, spin-up, steering "
            "steps. Per model: the share of its squared error in those states, and its RMSE there / in the rest.", "",
            "| plant | fold (left out) | channel | transient states | MF: SSE share | MF: RMSE transient / steady "
            "| refit: SSE share | refit: RMSE transient / steady | fused: SSE share | fused: RMSE transient / steady |",
            "|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for f in folds:
        for ch in OUTPUTS:
            per = [r for r in (f.regimes.get(m, {}).get(ch) for m in REGIME_MODELS) if r is not None]
            if len(per) < len(REGIME_MODELS):
                continue
            share = 100 * (per[0]["transient_share"] or 0.0)
            rows.append(f"| {f.plant} | {f.kind}: {f.left_out} | {ch} | {share:.1f} % | "
                        + " | ".join(cell(r) for r in per) + " |")
    return rows


def write_report(result: SuiteResult, out_dir: Path) -> Path:
    """eval.md (tables), eval.json (everything) and eval_ratios.png into out_dir; returns eval.md."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "eval.json").write_text(json.dumps(_as_json(result), indent=1, allow_nan=False) + "\n", encoding="utf-8")
    plot = _plot_ratios(result, out_dir / "eval_ratios.png")
    v = verdicts(result)
    noise = "; ".join(f"{p}: " + ", ".join(f"{ch} {n[ch]:g} {UNITS[ch]}" for ch in OUTPUTS)
                      for p, n in result.noise.items())
    lines = [
        f"# Fusion generalisation suite ({result.size})",
        "",
        f"Command: `{result.command}`  ",
        f"Seed {result.seed}; {len(result.folds)} folds in {result.seconds:.0f} s. Node tyre: the default profile's. "
        "Plants:",
        "",
        *[f"- `{PLANTS[p].name}`: {PLANTS[p].description}" for p in result.noise],
        "",
        f"Reference noise floor σ (the plant's sensor noise): {noise}.",
        "Excess RMSE = sqrt(max(RMSE² − σ², 0)). A fold counts for the Fx/Fy goal when the best single model's "
        f"excess is above {FLOOR_FACTOR:g} σ. Goal: fused / best single ≤ {GOAL_VS_BEST} (excess) on every fold that "
        "counts, fused below both blends (RMSE); Mz: fused ≤ MF (RMSE). *refit* is the fold's refit MF alone (the "
        "physics the fused force sits on; compared, not a best-single candidate): refit / best is its excess ratio "
        "(Mz: refit / MF RMSE), fused / refit the fused excess over it (> 1: the network hurts on top of the refit).",
        "",
        "## Ratios per fold and overall",
        "",
        "| plant | fold (left out) | channel | best single, excess | counts | fused / best (excess) | refit / best "
        "| fused / refit | fused / linear | fused / sigmoid | fused / MF | goal |",
        "|---|---|---|---|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for f in result.folds + result.overall:
        lines += _ratio_rows(f)
    lines += ["", "## Uncertainty: held-out ±2σ coverage of the fused force (goal 90–98 %)", "",
              "| plant | fold (left out) | Fx | Fy | Mz |", "|---|---|---:|---:|---:|"]
    for f in result.folds + result.overall:
        cells = [f"{100 * f.coverage[ch]:.1f} %" if ch in f.coverage else "—" for ch in OUTPUTS]
        lines.append(f"| {f.plant} | {f.kind}: {f.left_out} | " + " | ".join(cells) + " |")
    lines += _regime_rows(result.folds + result.overall)
    lines += ["", f"![ratios]({plot.name})", "", f"## Where the fusion loses ({len(v['losses'])})", "",
              *([f"- {x}" for x in v["losses"]] or ["- nowhere"]), "",
              f"## Goal not met ({len(v['failures'])})", "", *([f"- {x}" for x in v["failures"]] or ["- none"]), "",
              f"## Where the fusion wins ({len(v['wins'])})", "", *[f"- {x}" for x in v["wins"]], "",
              "## Metrics per fold and overall", "",
              f"Accuracy: the {DISSERTATION_LABEL}; *per bag* is the mean of each held-out bag's figure (each with "
              "its own peak), *pooled* uses one peak over all the fold's held-out bags (the seed's figure).", "",
              "| plant | fold (left out) | channel | model | RMSE | excess RMSE | accuracy per bag (%) "
              "| accuracy pooled (%) |",
              "|---|---|---|---|---:|---:|---:|---:|"]
    for f in result.folds + result.overall:
        lines += _metrics_rows(f)
    if result.hidden:
        lines += ["", "## Unknown road friction (the test bags carry no road_friction)", "",
                  "Each fold's network (trained on its training cells with road_friction observed"
                  + (", plus the copies without it of half of them" if result.train_on_hidden else "")
                  + ") is scored here on the held-out cells' copies without "
                  "road_friction (the node then uses `defaults.road_friction`, 1). *network* is the learned "
                  "correction itself; *fused* is what the node serves: the Magic Formula for such a state "
                  "(`fusion.inference.friction_fallback`; the network column is why). Goal: fused ≤ MF (RMSE) "
                  f"on every channel, unless both are within {FLOOR_FACTOR:g} σ of the floor.", "",
                  "| plant | fold (left out) | channel | MF RMSE | network RMSE | network / MF | fused / MF | "
                  "linear / MF | goal |",
                  "|---|---|---|---:|---:|---:|---:|---:|---|"]
        for f in result.hidden:
            for ch in OUTPUTS:
                m, r = f.metrics, f.ratios[ch]
                if r.get("unmeasured"):
                    continue
                net = m["learned_unguarded"][ch]["rmse"]
                lines.append(f"| {f.plant} | {f.kind}: {f.left_out} | {ch} | {m['pacejka'][ch]['rmse']:.1f} | "
                             f"{net:.1f} | {_fmt(_ratio(net, m['pacejka'][ch]['rmse']))} | "
                             f"**{_fmt(r['vs_pacejka'])}** | "
                             f"{_fmt(_ratio(m['linear'][ch]['rmse'], m['pacejka'][ch]['rmse']))} | "
                             f"{'pass' if r['passes_unknown_mu'] else '**FAIL**'} |")
        lines += ["", f"Not met without road_friction: {len(v['unknown_mu_failures'])}", "",
                  *[f"- {x}" for x in v["unknown_mu_failures"]]]
    lines += ["", "## Folds", ""]
    for f in result.folds:
        lines.append(f"- {f.plant} / {f.kind} {f.left_out}: {f.samples} held-out samples, {f.seconds:.0f} s; "
                     f"relaxation scale {f.relaxation_scale[0]:.2f} / {f.relaxation_scale[1]:.2f}; "
                     f"held out {', '.join(f.test_bags)}")
    report = out_dir / "eval.md"
    report.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return report


def _as_json(result: SuiteResult) -> dict[str, Any]:
    def fold(f: FoldResult) -> dict[str, Any]:
        return {"plant": f.plant, "kind": f.kind, "left_out": f.left_out, "test_bags": f.test_bags,
                "train_bags": f.train_bags, "samples": f.samples, "seconds": round(f.seconds, 2),
                "friction": f.friction, "coverage_2sigma": f.coverage, "regimes": _json_safe(f.regimes),
                "relaxation_scale": list(f.relaxation_scale),
                "metrics": f.metrics, "ratios": _json_safe(f.ratios)}
    return {"size": result.size, "seed": result.seed, "command": result.command, "seconds": round(result.seconds, 1),
            "noise": result.noise, "folds": [fold(f) for f in result.folds],
            "overall": [fold(f) for f in result.overall], "hidden_friction": [fold(f) for f in result.hidden],
            "verdicts": verdicts(result), "train_on_hidden": result.train_on_hidden}


def _json_safe(tree: Any) -> Any:
    if isinstance(tree, dict):
        return {k: _json_safe(v) for k, v in tree.items()}
    if isinstance(tree, float) and not math.isfinite(tree):
        return None
    return tree


def _plot_ratios(result: SuiteResult, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plants = list(result.noise)
    fig, axes = plt.subplots(len(plants), 1, figsize=(11, 3.2 * len(plants)), squeeze=False)
    for ax, plant in zip(axes[:, 0], plants, strict=True):
        folds = [f for f in result.folds + result.overall if f.plant == plant]
        x = np.arange(len(folds))
        for j, (ch, key) in enumerate((("Fx", "vs_best_single"), ("Fy", "vs_best_single"), ("Mz", "vs_pacejka"))):
            vals = [f.ratios[ch].get(key) or np.nan for f in folds]
            versus = "best single (excess)" if ch != "Mz" else "MF"
            ax.bar(x + (j - 1) * 0.27, vals, width=0.27, label=f"{ch}: fused / {versus}")
        ax.axhline(GOAL_VS_BEST, color="k", ls="--", lw=0.8)
        ax.axhline(1.0, color="tab:red", ls=":", lw=0.8)
        ax.set_xticks(x, [f"{f.kind}:\n{f.left_out}" for f in folds], fontsize=7)
        ax.set_ylabel("ratio")
        ax.set_title(f"plant {plant}: below the dashed line meets the Fx/Fy goal, above the red line the fusion loses",
                     fontsize=9)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
