"""The fit's data: bag samples replayed through the node's physics, and the model's forces on them.

The bags are replayed by `tyre_node.fusion.dataset.load_bags` (the trainer's replay: the node's
`parse_state`, `StateRules` and `physics.wheel.replay`, relaxation included). The fit evaluates the
Magic Formula at the **relaxed** slips of that replay (kappa', alpha'), i.e. what the node serves
with `pacejka.transient: true`: transient driving data then fits the slips the tyre really had.
The relaxation lengths follow the tyre (MF 6.x sigma = K/C), so after a pass the samples are
replayed again with the fitted tyre (`replayed`), and the forces the fit reports are those of
`node_forces`: `physics.wheel.replay` of a `WheelModel` built on the fitted properties, the node's
own evaluator.

The steady stages leave out rows where the MF coefficients do not decide the force: below
`min_speed` (the low-speed range, where MF-Tyre and real tyres add slip damping the steady MF does
not have; rig data are taken at constant speed for the same reason) and where the relaxed slip is
more than `transient_limit` away from the kinematic one (strong transients, decided by the
relaxation model). The relaxation stage and every reported RMSE use all rows.

Residuals are in N and N m divided by each channel's RMS over the training data (`FitData.scale`),
so Fx, Fy and Mz count alike in a stage that fits several channels.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from tyre_node.contract import FORCE_CHANNELS
from tyre_node.fusion.dataset import SampleSet
from tyre_node.fusion.features import fxfymz
from tyre_node.physics.mf import WHEEL_OUTPUTS, MagicFormula
from tyre_node.physics.tir import TyreProperties
from tyre_node.physics.wheel import WheelModel, replay

CHANNELS: tuple[str, ...] = FORCE_CHANNELS
BLOCK_SECONDS = 1.0     # the bootstrap's blocks
CLUSTER_SECONDS = 1.0   # the robust CI's clusters (per bag: all its wheels)
MIN_SAMPLES = 200
DEFAULT_MIN_SPEED = 5.0          # m/s
DEFAULT_TRANSIENT_LIMIT = 0.005  # |kappa' - kappa| and |alpha' - alpha| (rad)


class FitDataError(ValueError):
    """Data the fit cannot use (no samples, NaN, too few): the message says what and where."""


@dataclass
class FitData:
    """Paired samples with the MF inputs at the relaxed slips, the reference and channel weights."""

    samples: SampleSet
    reference: np.ndarray            # (N, 3) Fx, Fy, Mz
    scale: np.ndarray                # (3,) RMS of each reference channel (the residual weights)
    block: np.ndarray                # (N,) 1 s block id (per stream), for the block bootstrap
    cluster: np.ndarray              # (N,) 1 s block id per bag (all its wheels), for the robust CI
    steady: np.ndarray               # (N,) bool: rows the steady stages fit (see the module docstring)
    min_speed: float = DEFAULT_MIN_SPEED
    transient_limit: float = DEFAULT_TRANSIENT_LIMIT

    def __len__(self) -> int:
        return len(self.samples)

    def inputs(self, index: np.ndarray | slice = slice(None)) -> dict[str, np.ndarray]:
        """`MagicFormula.evaluate` keyword inputs at the relaxed slips for the rows `index`."""
        op, relaxed = self.samples.op, self.samples.relaxed
        return {"Fz": op["Fz"][index], "kappa": relaxed[index, 0], "alpha": relaxed[index, 1],
                "gamma": op["gamma"][index], "phit": op["phit"][index], "Vx": op["Vx"][index],
                "P": op["P"][index], "road_friction": op["road_friction"][index]}


def fit_data(samples: SampleSet, what: str = "training", min_speed: float = DEFAULT_MIN_SPEED,
             transient_limit: float = DEFAULT_TRANSIENT_LIMIT) -> FitData:
    """Check the samples and build the FitData (raises FitDataError)."""
    n = len(samples)
    if n < MIN_SAMPLES:
        raise FitDataError(f"{what} bags: only {n} states paired with a reference; the fit needs at "
                           f"least {MIN_SAMPLES}")
    reference = fxfymz(samples.reference)
    bad = ~np.isfinite(reference).all(axis=1)
    for column in samples.op.values():
        bad |= ~np.isfinite(column)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        where = f"{samples.streams[int(samples.stream[first])]} at stamp {int(samples.stamp_ns[first])} ns"
        raise FitDataError(f"{what} bags: {int(bad.sum())} samples hold NaN or inf (first in {where})")
    scale = np.sqrt(np.mean(reference ** 2, axis=0))
    if not (scale > 0).all():
        flat = [c for c, s in zip(CHANNELS, scale, strict=True) if not s > 0]
        raise FitDataError(f"{what} bags: the reference {', '.join(flat)} is zero throughout")
    steady = steady_rows(samples, min_speed, transient_limit)
    if steady.sum() < MIN_SAMPLES:
        raise FitDataError(f"{what} bags: only {int(steady.sum())} of {n} samples are at |Vx| >= {min_speed:g} m/s "
                           f"and within {transient_limit:g} of steady slip; the fit needs at least {MIN_SAMPLES}")
    return FitData(samples, reference, scale, _blocks(samples, samples.stream),
                   _blocks(samples, samples.bag, CLUSTER_SECONDS), steady, min_speed, transient_limit)


def steady_rows(samples: SampleSet, min_speed: float, transient_limit: float) -> np.ndarray:
    """Rows at |Vx| >= min_speed whose relaxed slips are within transient_limit of the kinematic ones."""
    op, relaxed = samples.op, samples.relaxed
    return ((np.abs(op["Vx"]) >= min_speed) & (np.abs(relaxed[:, 0] - op["kappa"]) <= transient_limit)
            & (np.abs(relaxed[:, 1] - op["alpha"]) <= transient_limit))


def _blocks(samples: SampleSet, group: np.ndarray, seconds: float = BLOCK_SECONDS) -> np.ndarray:
    """A block id per sample: one per group (stream or bag) and second of its stamps."""
    block = np.empty(len(samples), np.int64)
    offset = 0
    for s in np.unique(group):
        rows = np.flatnonzero(group == s)
        t = (samples.stamp_ns[rows] - samples.stamp_ns[rows].min()) * 1e-9
        ids = np.floor(t / seconds).astype(np.int64)
        block[rows] = offset + ids
        offset += int(ids.max()) + 1
    return block


def subsample(rows: np.ndarray, limit: int, seed: int) -> np.ndarray:
    """At most `limit` of the row indices `rows`, drawn without replacement for `seed`, sorted (deterministic)."""
    rows = np.asarray(rows)
    if len(rows) <= limit:
        return np.sort(rows)
    return np.sort(np.random.default_rng(seed).choice(rows, size=limit, replace=False))


def mf_forces(mf: MagicFormula, values: Mapping[str, float], inputs: Mapping[str, np.ndarray],
              channels: Sequence[str]) -> np.ndarray:
    """(N, len(channels)) MF outputs with `values` replacing the file's parameters (no recompilation)."""
    r = mf.evaluate_with(values, tuple(channels), **inputs)
    return np.stack([np.asarray(getattr(r, c), float) for c in channels], axis=1)


class VariedMF:
    """A MagicFormula seen through `evaluate_with(values)`: what `physics.wheel.replay` calls, so
    the replay (relaxation included) runs with trial values without compiling per trial."""

    def __init__(self, mf: MagicFormula, values: Mapping[str, float]) -> None:
        self.mf, self.values = mf, dict(values)
        self.tp = mf.tp
        self.use_mode = mf.use_mode

    def evaluate(self, Fz: Any, kappa: Any, alpha: Any, gamma: Any = 0.0, phit: Any = 0.0, Vx: Any = None,
                 P: Any = None, omega: Any = None, road_friction: Any = 1.0,
                 outputs: Sequence[str] | None = None) -> Any:
        return self.mf.evaluate_with(self.values, tuple(outputs or WHEEL_OUTPUTS), Fz, kappa, alpha, gamma, phit,
                                     Vx, P, omega, road_friction)


def transient_model(model: WheelModel, mf: Any) -> WheelModel:
    """The node's wheel model with another MF and the Magic Formula evaluated on the relaxed slips."""
    return dataclasses.replace(model, mf=mf, pacejka_transient=True)


def replayed(model: WheelModel, samples: SampleSet) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Replay every stream of `samples` through `model` in stamp order: ((N, 2) relaxed slips,
    (N, 6) pacejka wrench, (N, 6) brush wrench). States the bags held without a reference are not in `samples`; a gap
    they leave longer than the model's max_gap restarts the slip state, as in the node."""
    relaxed = np.empty((len(samples), 2))
    wrench = np.empty((len(samples), 6))
    brush = np.empty((len(samples), 6))
    op = samples.op
    for s in np.unique(samples.stream):
        rows = np.flatnonzero(samples.stream == s)
        rows = rows[np.argsort(samples.stamp_ns[rows], kind="stable")]
        inputs = {k: op[k][rows] for k in ("Fz", "kappa", "alpha", "gamma", "Vx", "P", "phit", "road_friction")}
        out = replay(model, inputs, samples.stamp_ns[rows])
        relaxed[rows, 0], relaxed[rows, 1] = out.kappa_relaxed, out.alpha_relaxed
        wrench[rows], brush[rows] = out.pacejka, out.brush
    return relaxed, wrench, brush


def with_relaxed(data: FitData, relaxed: np.ndarray) -> FitData:
    """The same data with other relaxed slips (after a replay with the fitted tyre)."""
    samples = dataclasses.replace(data.samples, relaxed=relaxed)
    return dataclasses.replace(data, samples=samples,
                               steady=steady_rows(samples, data.min_speed, data.transient_limit))


def node_outputs(model: WheelModel, tyre: TyreProperties,
                 samples: SampleSet) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(relaxed, pacejka, brush) the node computes for `tyre` with `pacejka.transient: true` (its own evaluator)."""
    return replayed(transient_model(model, MagicFormula(tyre, use_mode=model.use_mode)), samples)


def node_forces(model: WheelModel, tyre: TyreProperties, samples: SampleSet) -> np.ndarray:
    """(N, 3) Fx, Fy, Mz the node serves for `tyre` with `pacejka.transient: true`."""
    return fxfymz(node_outputs(model, tyre, samples)[1])
