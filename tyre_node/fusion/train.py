"""Training the fusion network: deterministic, early-stopped, one process or torchrun/DDP.

`fit(train, val, constants, config)` trains on prepared arrays; `run_training(job)` is the whole
`tyre train` pipeline: replay the bags, split, fit, evaluate every model on held-out data, write the
checkpoint and the report.

- Determinism: `torch.manual_seed(seed)`, one seeded generator for the shuffles, deterministic
  algorithms; the same seed, data and thread count give bit-identical weights.
- Ensemble: `members` networks trained side by side on the same batches, each from its own random
  initialisation (one batched forward for all of them, `network.FusionNet`).
- Loss: per member, mean squared error of its guarded (Fx, Fy, Mz) against the reference, each
  channel divided by its mean square on the training set (so Mz counts as much as the forces),
  summed over the members; plus `asymmetry_prior` times the squared weights of the asymmetric heads
  (the symmetry prior, `network.py`). A channel the reference
  does not measure (`channels.py`: named, NaN throughout or zero throughout; decided before the fit)
  has no loss and falls back to the MF; a NaN sample of a measured channel is masked out of its loss.
- Uncertainty: after the fit, the spread's calibration (`uncertainty.fit_calibration`) is fitted on
  the early-stopping split.
- Early stopping: on the validation loss, patience `patience` epochs; the best epoch's weights are
  kept; the learning rate halves after `lr_patience` epochs without improvement.
- Devices: CPU by default, CUDA when present (`device="auto"`).
- torchrun: when WORLD_SIZE > 1 the process group is initialised (gloo on CPU, nccl on CUDA) and the
  model is wrapped in DistributedDataParallel. Each global batch of `batch_size` is split across the
  ranks, so the optimisation (and its quality) matches one process; only rank 0 writes files.
  Every rank replays the bags itself (the replay is deterministic, so they hold the same data).
"""
from __future__ import annotations

import copy
import os
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from tyre_node.fusion.channels import ChannelPlan, blank_unmeasured, measured_mask, plan_channels
from tyre_node.fusion.dataset import SampleSet
from tyre_node.fusion.features import (
    DEFAULT_ASYMMETRY_PRIOR,
    DEFAULT_MEMBERS,
    Normalisation,
    TyreConstants,
    build_features,
    force_scale,
    fxfymz,
)
from tyre_node.fusion.network import DEFAULT_HIDDEN, FusionNet, guard_bounds
from tyre_node.fusion.refit import DEFAULT_REFIT, DEFAULT_REFIT_KAPPA
from tyre_node.fusion.relaxation_scale import DEFAULT_SCALE, UNIT


@dataclass
class TrainConfig:
    seed: int = 0
    max_epochs: int = 200
    patience: int = 15
    lr_patience: int = 5
    batch_size: int = 512
    learning_rate: float = 3e-3
    hidden: tuple[int, ...] = DEFAULT_HIDDEN
    members: int = DEFAULT_MEMBERS
    # weight of |A|^2 + |c|^2 (the asymmetric heads) in the loss: the symmetry prior's strength
    asymmetry_prior: float = DEFAULT_ASYMMETRY_PRIOR
    device: str = "auto"
    threads: int | None = None
    progress: bool = True
    unmeasured: tuple[str, ...] = ()  # outputs without a reference (`channels.py`): no loss, MF fallback
    refit: str = DEFAULT_REFIT        # the MF refit under the network (`refit.py`): a `tyre fit` preset or "none"
    refit_kappa: str = DEFAULT_REFIT_KAPPA  # the slip ratio the refit MF is evaluated at (`refit.py`)
    relaxation_scale: str = DEFAULT_SCALE   # "fit" the fused path's relaxation lengths or "none" (relaxation_scale.py)


@dataclass
class Arrays:
    """What the network trains on: raw features, the MF's (Fx, Fy, Mz), force scale, reference."""
    features: np.ndarray
    pacejka: np.ndarray
    S: np.ndarray
    reference: np.ndarray
    # for the uncertainty calibration: the whole reference wrench and the MF's (Fz, Mx, My), which the
    # fused wrench passes through (None: only Fx, Fy, Mz are calibrated)
    wrench: np.ndarray | None = None
    mf_passthrough: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.S)


@dataclass
class TrainResult:
    tensors: dict[str, np.ndarray]
    hidden: tuple[int, ...]
    history: list[dict[str, float]]
    best_epoch: int
    epochs_run: int
    seconds: float
    world_size: int
    device: str
    samples: int
    shrinkage: tuple[float | None, ...] = (None, None, None)  # `uncertainty.fit_shrinkage`, on the validation split


def prepare(samples: SampleSet, constants: TyreConstants, mf: Any = None, transient: bool = False) -> Arrays:
    """The arrays the network trains on; with `mf` (the refit MF, `refit.py`) the residual and the MF
    features are of that MF (`refit.refit_forces`; `transient` is the node's `pacejka.transient`), else
    of the base MF the samples were replayed with."""
    bru = fxfymz(samples.brush)
    if mf is None:
        pac = fxfymz(samples.pacejka)
    else:
        from tyre_node.fusion.refit import refit_forces

        pac = refit_forces(mf, samples.op, samples.relaxed, transient)
    return Arrays(build_features(samples.op, pac, bru, samples.relaxed, constants), pac,
                  force_scale(samples.op["Fz"], samples.op["road_friction"]), fxfymz(samples.reference),
                  np.asarray(samples.reference, float), np.asarray(samples.pacejka, float)[:, 2:5])


def _distributed() -> tuple[int, int]:
    """(world size, rank); initialises the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 1, 0
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if torch.cuda.is_available() else "gloo")
    return dist.get_world_size(), dist.get_rank()


def rank() -> int:
    """This process's rank (0 outside torchrun; stays valid after the process group is destroyed)."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        return dist.get_rank()
    return int(os.environ.get("RANK", "0"))


def _device(name: str, world: int) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and world > 1:
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return torch.device(name)


def _tensors(a: Arrays, device: torch.device, unmeasured: tuple[str, ...]) -> tuple[torch.Tensor, ...]:
    """features, MF, S, reference (0 where unmeasured) and the measured mask (1/0), on `device`."""
    mask = measured_mask(a.reference, unmeasured)
    ref = np.where(mask, a.reference, 0.0)
    return tuple(torch.as_tensor(x, dtype=torch.float32, device=device)
                 for x in (a.features, a.pacejka, a.S, ref, mask))


def _loss(model: torch.nn.Module, net: FusionNet, x: torch.Tensor, pac: torch.Tensor, S: torch.Tensor,
          ref: torch.Tensor, mask: torch.Tensor, weights: torch.Tensor, prior: float) -> torch.Tensor:
    # each member's guarded forces (K, N, 3), through the DDP wrapper when there is one (its forward
    # hooks synchronise the gradients)
    err = (model(x, pac, S, members=True) - ref) * mask
    return (err * err * weights).mean(dim=1).sum() + prior * net.asymmetry_penalty()


@torch.no_grad()
def _evaluate(net: torch.nn.Module, data: tuple[torch.Tensor, ...], weights: torch.Tensor,
              chunk: int = 65536) -> float:
    """The members' validation loss (summed over the members, as `_loss` without the prior)."""
    x, pac, S, ref, mask = data
    total = torch.zeros((), dtype=torch.float64, device=x.device)
    for i in range(0, len(S), chunk):
        err = (net(x[i:i + chunk], pac[i:i + chunk], S[i:i + chunk], members=True) - ref[i:i + chunk]) \
            * mask[i:i + chunk]
        total += (err * err * weights).sum().double()
    return float(total / len(S))


def fit(train: Arrays, val: Arrays, constants: TyreConstants, config: TrainConfig) -> TrainResult:
    """Train a FusionNet; returns the checkpoint tensors of the best validation epoch."""
    start = time.perf_counter()
    world, my_rank = _distributed()
    # One intra-op thread per process: the matrices are far too small for threads to pay off (on
    # 2 shared cores two threads ran a step ~20x slower); use torchrun processes for more cores.
    torch.set_num_threads(config.threads or 1)
    torch.manual_seed(config.seed)
    torch.use_deterministic_algorithms(True)
    device = _device(config.device, world)
    norm = Normalisation.fit(train.features)
    mask = measured_mask(train.reference, config.unmeasured)
    # an unmeasured value's bound is the MF's: the fused force falls back to it there
    force_bound, moment_bound = guard_bounds(np.where(mask, train.reference, train.pacejka), train.S, constants.R0)
    net = FusionNet(norm.center, norm.scale, constants.R0, force_bound, moment_bound, config.hidden,
                    config.members, config.unmeasured).to(device)
    model: torch.nn.Module = net
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel

        model = DistributedDataParallel(net, device_ids=[device.index] if device.type == "cuda" else None)
    weights = torch.as_tensor(_channel_weights(train.reference, mask), dtype=torch.float32, device=device)
    train_t, val_t = _tensors(train, device, config.unmeasured), _tensors(val, device, config.unmeasured)
    optimiser = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=0.0)
    schedule = torch.optim.lr_scheduler.ReduceLROnPlateau(optimiser, factor=0.5, patience=config.lr_patience)
    generator = torch.Generator().manual_seed(config.seed)
    n = len(train)
    batch = max(world, min(config.batch_size, n))
    steps = n // batch
    best, best_state, best_epoch, stale, history = float("inf"), copy.deepcopy(net.state_dict()), 0, 0, []
    epochs = tqdm(range(1, config.max_epochs + 1), desc="training", unit="epoch",
                  disable=not config.progress or my_rank != 0)
    epoch = 0
    for epoch in epochs:
        model.train()
        order = torch.randperm(n, generator=generator).to(device)
        running = 0.0
        for s in range(steps):
            idx = order[s * batch:(s + 1) * batch][my_rank::world]
            optimiser.zero_grad(set_to_none=True)
            x, pac, S, ref, measured = (t[idx] for t in train_t)
            loss = _loss(model, net, x, pac, S, ref, measured, weights, config.asymmetry_prior)
            loss.backward()
            optimiser.step()
            running += float(loss.detach())
        model.eval()
        val_loss = _evaluate(net, val_t, weights)
        schedule.step(val_loss)
        history.append({"epoch": epoch, "train_loss": running / max(steps, 1), "val_loss": val_loss,
                        "lr": optimiser.param_groups[0]["lr"]})
        epochs.set_postfix(train=f"{running / max(steps, 1):.4f}", val=f"{val_loss:.4f}")
        if val_loss < best * (1.0 - 1e-4):
            best, best_state, best_epoch, stale = val_loss, copy.deepcopy(net.state_dict()), epoch, 0
        else:
            stale += 1
            if stale >= config.patience:
                break
    net.load_state_dict(best_state)
    shrinkage = shrink(net, constants, val)
    tensors = checkpoint_tensors(net, constants, calibrate(net, constants, val, shrinkage))
    return TrainResult(tensors, tuple(config.hidden), history, best_epoch, epoch,
                       time.perf_counter() - start, world, str(device), n, shrinkage=shrinkage)


def _served(tensors: dict[str, np.ndarray], hidden: tuple[int, ...], unmeasured: tuple[str, ...],
            shrinkage: tuple[float | None, ...], refit: dict[str, float] | None = None, model: Any = None,
            refit_kappa: str = "kinematic", relaxation_scale: tuple[float, float] = UNIT,
            refit_sigma: dict[str, float] | None = None) -> Any:
    """The served (numpy, float64) fusion of checkpoint tensors held in memory, not written: the refit MF
    at `refit_kappa`, the features of `model`'s relaxation at `relaxation_scale`, the refit's unexcited
    names `refit_sigma` (as the checkpoint will record them)."""
    from tyre_node.fusion.checkpoint import Checkpoint
    from tyre_node.fusion.inference import LearnedFusion

    return LearnedFusion(Checkpoint(Path("draft.safetensors"), {k: np.asarray(v, float) for k, v in tensors.items()},
                                    hidden, "", unmeasured=unmeasured, refit=refit or {}, shrinkage=shrinkage,
                                    refit_kappa=refit_kappa, relaxation=getattr(model, "relaxation", "linear"),
                                    relaxation_scale=relaxation_scale, refit_sigma=refit_sigma or {}),
                         model)


def _draft(net: FusionNet, constants: TyreConstants, shrinkage: tuple[float | None, ...] = (None, None, None)) -> Any:
    """The served fusion of the trained ensemble, before its calibration is known (a placeholder one)."""
    placeholder = np.tile([0.0, 1.0], (6, 1))
    return _served(checkpoint_tensors(net, constants, placeholder), net.hidden, net.unmeasured, shrinkage)


def shrink(net: FusionNet, constants: TyreConstants, val: Arrays) -> tuple[float | None, ...]:
    """The shrinkage of the correction towards the MF (`uncertainty.fit_shrinkage`) on the validation arrays."""
    from tyre_node.fusion.uncertainty import fit_shrinkage

    draft = _draft(net, constants)
    forces = draft.member_forces(val.pacejka, val.S, draft.correction(val.features))
    reference = blank_unmeasured(np.asarray(val.reference, float), net.unmeasured)
    return fit_shrinkage(val.pacejka, forces.mean(axis=1), forces.var(axis=1), reference)


def calibrate(net: FusionNet, constants: TyreConstants, val: Arrays,
              shrinkage: tuple[float | None, ...] = (None, None, None)) -> np.ndarray:
    """The (6, 2) `calibration.std` of the trained ensemble, fitted on the validation arrays: the
    served (numpy, float64) members' spread and fused residual (with the shrinkage), so the calibration
    is of what serves. An unmeasured channel's residual is unknown (NaN): it gets no spread scale and a
    1 N floor."""
    from tyre_node.fusion.uncertainty import LEARNED_COMPONENTS, fit_calibration

    draft = _draft(net, constants, shrinkage)
    corrections = draft.correction(val.features)
    fused, _ = draft.combine(val.pacejka, val.S, corrections)
    variance = np.zeros((len(val), 6))
    variance[:, list(LEARNED_COMPONENTS)] = draft.member_forces(val.pacejka, val.S, corrections).var(axis=1)
    if val.wrench is None or val.mf_passthrough is None:  # only (Fx, Fy, Mz) known: NaN (ignored) for the rest
        unknown = np.full((len(val), 3), np.nan)
        wrench = np.column_stack([val.reference[:, :2], unknown, val.reference[:, 2]])
        passthrough = unknown
    else:
        wrench, passthrough = val.wrench, val.mf_passthrough
    residual = wrench - np.column_stack([fused[:, :2], passthrough, fused[:, 2]])
    residual[:, list(LEARNED_COMPONENTS)] = blank_unmeasured(residual[:, list(LEARNED_COMPONENTS)], net.unmeasured)
    return fit_calibration(variance, residual)


def _channel_weights(reference: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """1 / mean square of each channel's measured reference (0 for a channel with none): each measured
    channel counts equally in the loss. `channels.plan_channels` has refused all-zero channels, so the
    mean square of a measured channel is > 0."""
    count = mask.sum(axis=0)
    measured = np.where(mask, reference, 0.0)
    mean_square = (measured * measured).sum(axis=0) / np.maximum(count, 1)
    if np.any((count > 0) & (mean_square <= 0)):
        raise ValueError("a measured reference channel is zero in every training sample (see fusion/channels.py)")
    return np.where(count > 0, 1.0 / np.where(mean_square > 0, mean_square, 1.0), 0.0)


def checkpoint_tensors(net: FusionNet, constants: TyreConstants, calibration: np.ndarray) -> dict[str, np.ndarray]:
    """The tensors `checkpoint.save_checkpoint` stores for this network."""
    tensors: dict[str, np.ndarray] = {}
    for i, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
        tensors[f"mlp.{2 * i}.weight"] = w.detach().cpu().numpy()
        tensors[f"mlp.{2 * i}.bias"] = b.detach().cpu().numpy()
    tensors["asym.weight"] = net.asym_weight.detach().cpu().numpy()
    tensors["asym.bias"] = net.asym_bias.detach().cpu().numpy()
    tensors["calibration.std"] = np.asarray(calibration, float)
    tensors["norm.center"] = net.center.cpu().double().numpy()
    tensors["norm.scale"] = net.scale.cpu().double().numpy()
    tensors["tyre.constants"] = np.array([constants.FNOMIN, constants.R0, constants.NOMPRES])
    tensors["guard.bounds"] = np.array([float(net.force_bound), float(net.moment_bound)])
    return tensors


def split_blocks(samples: SampleSet, fraction: float, block_s: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(fit index, validation index): whole time blocks of each bag go to validation, all wheels
    together, so that neighbouring (correlated) samples do not straddle the split."""
    rng = np.random.default_rng(seed)
    block_ns = int(block_s * 1e9)
    is_val = np.zeros(len(samples), bool)
    for b in np.unique(samples.bag):
        in_bag = samples.bag == b
        block = (samples.stamp_ns[in_bag] - samples.stamp_ns[in_bag].min()) // block_ns
        ids = np.unique(block)
        n_val = max(1, int(round(fraction * len(ids)))) if len(ids) > 1 else 0
        chosen = rng.choice(ids, size=n_val, replace=False) if n_val else np.array([], dtype=ids.dtype)
        is_val[np.flatnonzero(in_bag)[np.isin(block, chosen)]] = True
    if not is_val.any() or is_val.all():  # one block only: fall back to a seeded random split
        is_val = rng.random(len(samples)) < fraction
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


@dataclass
class Trained:
    """`train_samples`' result: the refit, the network, the split, and the fusion as it will serve."""
    refit: Any            # refit.RefitOutcome
    result: TrainResult
    fit_idx: np.ndarray
    val_idx: np.ndarray
    fusion: Any           # inference.LearnedFusion (in memory, with the refit MF)
    scale: Any = None     # relaxation_scale.ScaleOutcome; None: not fitted (the node's relaxation lengths)


def train_samples(samples: SampleSet, model: Any, constants: TyreConstants, config: TrainConfig,
                  val_fraction: float = 0.15, block_s: float = 1.0, progress: bool = False) -> Trained:
    """Physics first, network second (`refit.py`): split, refit the MF (`config.refit`) on the fit
    split, fit the fused path's relaxation scale on it (`relaxation_scale.py`), train the residual
    network on top of both, and build the fusion the checkpoint will serve.
    `tyre train` and every fold of `tyre eval` run exactly this."""
    from tyre_node.fusion.dataset import relaxed_by
    from tyre_node.fusion.refit import fit_refit, refit_mf, relaxed_kappa
    from tyre_node.fusion.relaxation_scale import fit_relaxation_scale, scaled

    # whole time blocks of every bag: measured against holding back whole bags (2026-12-18, the suite's
    # scaling plant with the dry road left out), training on all bags was far better (fused Fx, Fy RMSE
    # 70.8, 174.8 N against 121.3, 327.8 N): the bags held back took excitation the network needed
    fit_idx, val_idx = split_blocks(samples, val_fraction, block_s, config.seed)
    train_part, val_part = samples.subset(fit_idx), samples.subset(val_idx)
    refit = fit_refit(train_part, model, config.refit, config.seed, config.unmeasured, progress)
    mf = refit_mf(model.mf.tp, refit.values, model.use_mode) if refit.values else None
    transient = relaxed_kappa(config.refit_kappa, model)
    scale = None
    if config.relaxation_scale == "fit":
        scale = fit_relaxation_scale(train_part, model, mf or model.mf, transient, config.unmeasured)
        if scale.scale != UNIT:  # the features and the refit MF see the slips the node's fused path will carry
            samples = replace(samples, relaxed=relaxed_by(samples, scaled(model, scale.scale)))
            train_part, val_part = samples.subset(fit_idx), samples.subset(val_idx)
    result = fit(prepare(train_part, constants, mf, transient), prepare(val_part, constants, mf, transient),
                 constants, config)
    fusion = _served(result.tensors, result.hidden, config.unmeasured, result.shrinkage, refit.values, model,
                     refit_kappa=config.refit_kappa, relaxation_scale=scale.scale if scale else UNIT,
                     refit_sigma=refit.sigma)
    return Trained(refit, result, fit_idx, val_idx, fusion, scale)


# --------------------------------------------------------------------------- the tyre train pipeline
@dataclass
class TrainJob:
    """Everything `tyre train` needs. `model` is the node's `physics.wheel.WheelModel`, `tyre` its
    TyreProperties; `eval_bags` are held out from training (reported on); when empty the report
    uses the early-stopping split of the training bags (and says so)."""
    train_bags: list[Path]
    output: Path
    model: Any
    tyre: Any
    rules: Any  # fusion.dataset.StateRules: the node's state defaults and bad-input limits
    eval_bags: list[Path] = field(default_factory=list)
    config: TrainConfig = field(default_factory=TrainConfig)
    report: bool = True
    profile: str = ""
    unmeasured: tuple[str, ...] = ()  # reference channels declared unmeasured (`tyre train --unmeasured`)


@dataclass
class TrainOutcome:
    checkpoint: Path
    metrics: dict[str, Any]
    predictions: dict[str, np.ndarray]
    held_out: SampleSet
    held_out_label: str
    result: TrainResult
    replay: dict[str, Any]
    report: Path | None = None
    channels: ChannelPlan = field(default_factory=lambda: ChannelPlan((), {}))


def baseline_predictions(samples: SampleSet, fusion: Any) -> dict[str, np.ndarray]:
    """(N, 3) Fx, Fy, Mz of pacejka, brush, linear, sigmoid and fused for the same samples."""
    from tyre_node.physics.blends import linear_blend, sigmoid_blend

    pac, bru = fxfymz(samples.pacejka), fxfymz(samples.brush)
    return {"pacejka": pac, "brush": bru, "linear": linear_blend(pac, bru), "sigmoid": sigmoid_blend(pac, bru),
            "fused": fusion.fuse_batch(samples.op, samples.pacejka, samples.brush, samples.relaxed)}


def held_out_coverage(samples: SampleSet, fusion: Any) -> dict[str, Any]:
    """The fused standard deviation checked on `samples`: per wrench component the share of samples
    whose reference lies within +-2 sigma (95.4 % for a calibrated Gaussian; NaN references are left
    out), the RMS sigma and the RMS residual, and the calibration (a, b) it came from."""
    from tyre_node.contract import WRENCH_CHANNELS as WRENCH
    from tyre_node.fusion.uncertainty import COVERAGE_SIGMAS, coverage

    fused, std = fusion.predict_batch(samples.op, samples.pacejka, samples.brush, samples.relaxed)
    served = np.column_stack([fused[:, :2], np.asarray(samples.pacejka, float)[:, 2:5], fused[:, 2]])
    residual = np.asarray(samples.reference, float) - served
    for ch in fusion.unmeasured:
        residual[:, WRENCH.index(ch)] = np.nan
    inside = coverage(residual, std)
    return {"sigmas": COVERAGE_SIGMAS, "members": fusion.members,
            "method": "ensemble spread, variance-scaled, plus a floor: sigma^2 = a^2 var + b^2, (a, b) fitted "
                      "on the early-stopping split (tyre_node/fusion/uncertainty.py)",
            "channels": {ch: {"coverage": float(inside[i]), "rms_std": float(np.sqrt(np.nanmean(std[:, i] ** 2))),
                              "rms_residual": float(np.sqrt(np.nanmean(residual[:, i] ** 2))),
                              "a": float(fusion.calibration[i, 0]), "b": float(fusion.calibration[i, 1])}
                         for i, ch in enumerate(WRENCH) if ch not in fusion.unmeasured}}


def _versions() -> dict[str, str]:
    import platform

    import safetensors

    from tyre_node import __version__

    return {"tyre_node": __version__, "torch": torch.__version__, "numpy": np.__version__,
            "safetensors": safetensors.__version__, "python": platform.python_version()}


def portable_path(path: str) -> str:
    """`path` relative to the working directory when it lies below it (as the bag paths are
    recorded), so a checkpoint's provenance does not name the machine that trained it."""
    if not path:
        return path
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def run_training(job: TrainJob) -> TrainOutcome:
    """Replay, split, fit, evaluate every model on held-out data, write checkpoint (+ report)."""
    from tyre_node.fusion.checkpoint import encode_checkpoint, write_checkpoint
    from tyre_node.fusion.dataset import load_bags, with_fusion_slips
    from tyre_node.fusion.inference import LearnedFusion
    from tyre_node.fusion.metrics import as_json, compare_models

    world, my_rank = _distributed()
    show = job.config.progress and my_rank == 0
    constants = TyreConstants.from_tir(job.tyre)
    samples, train_stats, train_hashes = load_bags(job.train_bags, job.model, job.rules, progress=show)
    plan = plan_channels(fxfymz(samples.reference), job.unmeasured)  # before the fit: say what is left out
    if my_rank == 0:
        if train_stats.no_road_friction:
            print(f"tyre train: note: {train_stats.no_road_friction} of {train_stats.states} training states carry "
                  "no road_friction: not trained on (their features would be relative to the default friction; "
                  "the node serves the Magic Formula for such states)", file=sys.stderr)
        for line in plan.messages():
            print(f"tyre train: note: {line}", file=sys.stderr)
    config = replace(job.config, unmeasured=plan.unmeasured)
    trained = train_samples(samples, job.model, constants, config, progress=show)
    result, fit_idx, val_idx = trained.result, trained.fit_idx, trained.val_idx
    if my_rank == 0:
        print(f"tyre train: {trained.refit.summary()}", file=sys.stderr)
    if my_rank == 0 and trained.refit.note:
        print(f"tyre train: note: MF refit: {trained.refit.note}", file=sys.stderr)
    if my_rank == 0 and trained.scale:
        print(f"tyre train: {trained.scale.summary()}", file=sys.stderr)
    if job.eval_bags:
        held_out, eval_stats, eval_hashes = load_bags(job.eval_bags, job.model, job.rules, progress=show)
        label = "held-out bags: " + ", ".join(p.name for p in job.eval_bags)
    else:
        held_out, eval_stats, eval_hashes = samples.subset(val_idx), None, []
        label = "the early-stopping blocks of the training bags (no --val bags given)"
    draft = trained.fusion
    held_out = with_fusion_slips(held_out, draft.fusion_model)
    predictions = baseline_predictions(held_out, draft)
    metrics = as_json(compare_models(predictions, blank_unmeasured(fxfymz(held_out.reference), plan.unmeasured)))
    uncertainty = held_out_coverage(held_out, draft)
    replay = {"train": train_stats.as_dict(), "eval": eval_stats.as_dict() if eval_stats else None}
    info = {
        "architecture_note": "fused = guarded mean over the ensemble of MF * (1 + bounded gain) + S * correction, "
                             "correction = mirror-averaged MLP + asymmetric head under a prior; friction-circle guard "
                             "(see tyre_node/fusion/network.py, docs/FUSION.md)",
        "tyre": {"name": job.tyre.name, "sha256": job.tyre.sha256}, "profile": portable_path(job.profile),
        "training": {"seed": job.config.seed, "bags": train_hashes, "eval_bags": eval_hashes,
                     "samples_fit": int(len(fit_idx)), "samples_early_stopping": int(len(val_idx)),
                     "best_epoch": result.best_epoch, "epochs_run": result.epochs_run,
                     "seconds": round(result.seconds, 2), "world_size": result.world_size,
                     "device": result.device, "batch_size": job.config.batch_size,
                     "learning_rate": job.config.learning_rate, "replay": replay},
        "normalisation": {"center": result.tensors["norm.center"].tolist(),
                          "scale": result.tensors["norm.scale"].tolist()},
        "guard": {"force_bound": float(result.tensors["guard.bounds"][0]),
                  "moment_bound": float(result.tensors["guard.bounds"][1])},
        "reference_channels": {"unmeasured": list(plan.unmeasured), "reasons": plan.reasons},
        "refit": {"preset": config.refit, "kappa": config.refit_kappa, **trained.refit.as_json()},
        "relaxation_scale_fit": trained.scale.as_json() if trained.scale else {"scale": list(UNIT), "fitted": False},
        "metrics": {"data": label, "samples": len(held_out), "models": metrics},
        "uncertainty": uncertainty,
        "versions": _versions(),
    }
    outcome = TrainOutcome(job.output, metrics, predictions, held_out, label, result, replay, channels=plan)
    if my_rank == 0:
        # validated and checked in memory first: a checkpoint the node would refuse is never written
        checkpoint, blob, sidecar = encode_checkpoint(job.output, result.tensors, result.hidden, info, plan.unmeasured,
                                                      trained.refit.values, result.shrinkage, config.refit_kappa,
                                                      job.model.relaxation, draft.relaxation_scale, draft.refit_sigma)
        served = LearnedFusion(checkpoint, job.model).fuse_batch(
            held_out.op, held_out.pacejka, held_out.brush, held_out.relaxed)
        if not np.allclose(served, predictions["fused"], rtol=1e-9, atol=1e-6):
            raise RuntimeError("the encoded checkpoint does not reproduce the evaluated predictions; nothing written")
        write_checkpoint(job.output, blob, sidecar)
        if job.report:
            from tyre_node.fusion.report import write_report

            outcome.report = write_report(outcome, info)
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
    return outcome
