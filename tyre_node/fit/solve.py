"""The staged robust least squares of `tyre fit`.

Per stage (`params.STAGES`: pure Fx, pure Fy, combined, Mz, relaxation), `scipy.optimize.least_squares`
(trust-region reflective, the parameters' physical bounds, soft_l1 loss with f_scale = 2 robust
sigmas of the stage's starting residual) fits that stage's names on that stage's channels only,
with the earlier stages' results held. The residual is evaluated on a deterministic subsample of
at most `FitConfig.max_samples` rows (`data.subsample`): the Jacobian by finite differences costs
one MF pass per parameter, and the MF runs at about 1 M points/s, so 1 M rows x 20 parameters per
iteration would not fit in the time budget (bench/bench_fit.py); the Fx and Fy stages ask the MF for
those forces only (`solve(moments=False)`, half the cost of a pass with Mz). The reported RMSE always
uses all rows. A stage's values the data do not excite or cannot pin down are held at base, one at a
time after the hopeless ones, and the stage refitted (`uncertainty.to_freeze`), unless `fit_all`
(`tyre fit --fit-all`). The whole sequence runs `passes` times; before each pass after the first the
samples are replayed with the fitted tyre, so the relaxed slips follow its relaxation lengths. Deterministic for a seed
(subsample, bootstrap draws; least_squares itself is deterministic).
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from scipy.optimize import least_squares

from tyre_node.fit.data import (
    CHANNELS,
    FitData,
    VariedMF,
    mf_forces,
    replayed,
    subsample,
    transient_model,
    with_relaxed,
)
from tyre_node.fit.params import FitParameter, Stage, by_stage
from tyre_node.fit.uncertainty import Z95, analyse, block_resample, classify, jacobian, strong_pairs, to_freeze
from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.wheel import WheelModel


@dataclass(frozen=True)
class FitConfig:
    max_samples: int = 100_000     # residual rows per stage (a deterministic subsample beyond)
    loss: str = "soft_l1"
    seed: int = 0
    passes: int = 2
    fit_all: bool = False          # keep unexcited / unidentified values fitted (`tyre fit --fit-all`)
    max_nfev: int = 200            # per least_squares call
    bootstrap: int = 0             # block-bootstrap resamples (0: Jacobian CI only)
    progress: bool = True


@dataclass
class ParameterFit:
    """One name's outcome. status: fitted | not excited | not identified (the last two hold the base
    value unless forced); method: where the CI came from."""

    name: str
    stage: str
    base: float
    value: float
    std: float
    ci: tuple[float, float]
    status: str
    method: str = "jacobian"
    sensitivity: float = float("nan")
    at_bound: bool = False
    estimate: float = float("nan")  # a held value: where the fit that held it had put it

    @property
    def fitted(self) -> bool:
        return self.status == "fitted" or self.status.startswith("forced")


@dataclass
class StageReport:
    name: str
    channels: tuple[str, ...]
    rows: int
    nfev: int = 0
    success: bool = True
    message: str = ""
    inflation: float = 1.0
    correlations: list[tuple[str, str, float]] = field(default_factory=list)
    seconds: float = 0.0               # wall time of the stage (least squares, Jacobians, refits)


@dataclass
class FitOutcome:
    values: dict[str, float]             # fitted names -> value (the ones written to the .tir)
    parameters: list[ParameterFit]
    stages: list[StageReport]
    data: FitData                        # with the relaxed slips of the fitted tyre
    pass_seconds: list[float] = field(default_factory=list)  # wall time of each pass (replay included)

    @property
    def converged(self) -> bool:
        return all(s.success for s in self.stages)


def fit(data: FitData, mf: MagicFormula, model: WheelModel, chosen: list[FitParameter],
        config: FitConfig = FitConfig()) -> FitOutcome:
    """Fit the `chosen` names of the base `mf` to `data` (see the module docstring)."""
    values: dict[str, float] = {}
    results: dict[str, ParameterFit] = {}
    stages: list[StageReport] = []
    pass_seconds = []
    for n_pass in range(config.passes):
        # after the first pass only the values it identified are refitted (the others stay held)
        active = chosen if not n_pass else [p for p in chosen if results[p.name].fitted]
        if n_pass and not active:
            break  # nothing was identified: the first pass's stage reports stand
        started = time.perf_counter()
        if n_pass and values:
            data = with_relaxed(data, replayed(transient_model(model, VariedMF(mf, values)), data.samples)[0])
        stages = []
        for stage, params in by_stage(active).items():
            job = _StageJob(stage, params, data, mf, model, config, label=f"pass {n_pass + 1}")
            report, fits = job.run(values)
            stages.append(report)
            for f in fits:
                results[f.name] = f
                if f.fitted:
                    values[f.name] = f.value
                else:
                    values.pop(f.name, None)
        pass_seconds.append(time.perf_counter() - started)
    parameters = [results[p.name] for p in chosen]
    if config.bootstrap:
        _bootstrap(parameters, chosen, data, mf, model, config, values)
    return FitOutcome(dict(values), parameters, stages, data, pass_seconds)


class _StageJob:
    """One stage on its rows: residuals, the least-squares loop with freezing, the analysis."""

    def __init__(self, stage: Stage, params: list[FitParameter], data: FitData, mf: MagicFormula,
                 model: WheelModel, config: FitConfig, label: str, rows: np.ndarray | None = None) -> None:
        self.stage, self.params, self.mf, self.model, self.config, self.label = stage, params, mf, model, config, label
        self.columns = [CHANNELS.index(c) for c in stage.channels]
        if rows is None:
            rows = _stream_rows(data, config.max_samples, config.seed) if stage.replay else \
                subsample(np.flatnonzero(data.steady), config.max_samples, config.seed)
        self.rows = rows
        self.reference = data.reference[rows][:, self.columns]
        self.scale = data.scale[self.columns]
        self.inputs = data.inputs(rows)
        self.samples = data.samples.subset(rows) if stage.replay else None
        self.clusters = np.repeat(data.cluster[rows], len(self.columns))

    def forces(self, values: dict[str, float]) -> np.ndarray:
        if self.samples is not None:
            wrench = replayed(transient_model(self.model, VariedMF(self.mf, values)), self.samples)[1]
            return wrench[:, [0, 1, 5]][:, self.columns]
        return mf_forces(self.mf, values, self.inputs, self.stage.channels)

    def residual_function(self, held: dict[str, float], names: list[str],
                          tick: Callable[[], object] | None = None) -> Callable[[np.ndarray], np.ndarray]:
        """The weighted residual of x (the values of `names`). The last x asked is remembered: least
        squares asks again for the x0 `_least_squares` scaled f_scale on, the analysis for its result."""
        last: list[tuple[bytes, np.ndarray]] = []

        def residual(x: np.ndarray) -> np.ndarray:
            key = np.asarray(x, dtype=float).tobytes()  # bit for bit: the very same x
            if last and last[0][0] == key:
                return last[0][1].copy()
            if tick is not None:
                tick()
            values = {**held, **{n: float(v) for n, v in zip(names, x, strict=True)}}
            r = ((self.forces(values) - self.reference) / self.scale).ravel()
            last[:] = [(key, r)]
            return r.copy()
        return residual

    def run(self, values: dict[str, float]) -> tuple[StageReport, list[ParameterFit]]:
        from tqdm import tqdm

        started = time.perf_counter()
        report = StageReport(self.stage.name, self.stage.channels, len(self.rows))
        free = list(self.params)
        start = {p.name: values.get(p.name, p.base) for p in self.params}
        held = {k: v for k, v in values.items() if k not in start}
        frozen: dict[str, ParameterFit] = {}
        fits: list[ParameterFit] = []
        with tqdm(desc=f"{self.label}: {self.stage.name} ({', '.join(self.stage.channels)})", unit=" evals",
                  disable=not self.config.progress, leave=False) as bar:
            while free:
                names = [p.name for p in free]
                fun = self.residual_function(held, names, functools.partial(bar.update, 1))
                x, ok, message, nfev = self._least_squares(fun, free, start)
                report.nfev += nfev
                report.success, report.message = ok, message
                r = fun(x)
                typical = np.array([p.typical for p in free])
                J = jacobian(fun, x, typical, r0=r)
                analysis = analyse(J, r, typical, self.clusters, x)
                report.inflation = analysis.inflation
                report.correlations = strong_pairs(analysis.correlation, names)
                offset = x - np.array([p.base for p in free])
                held_now = to_freeze(analysis, typical, offset)
                fits = [_parameter_fit(p, x[i], analysis.std[i], analysis.sensitivity[i], "fitted")
                        for i, p in enumerate(free)]
                if not held_now:
                    break
                if self.config.fit_all:
                    for f, status in zip(fits, classify(analysis, typical, offset), strict=True):
                        f.status = "fitted" if status == "fitted" else f"forced ({status})"
                    break
                start = {**start, **dict(zip(names, x, strict=True))}
                for j, why in held_now:
                    p = free[j]
                    frozen[p.name] = _parameter_fit(p, p.base, float(analysis.std[j]),
                                                    float(analysis.sensitivity[j]), why, estimate=float(x[j]))
                    start[p.name] = p.base
                    held[p.name] = p.base
                gone = {j for j, _ in held_now}
                free = [p for j, p in enumerate(free) if j not in gone]
        report.seconds = time.perf_counter() - started
        return report, fits + list(frozen.values())

    def _least_squares(self, fun: Callable[[np.ndarray], np.ndarray], free: list[FitParameter],
                       start: dict[str, float]) -> tuple[np.ndarray, bool, str, int]:
        x0 = np.array([start[p.name] for p in free])
        lower = np.array([p.lower for p in free])
        upper = np.array([p.upper for p in free])
        x0 = np.clip(x0, lower, upper)
        r0 = fun(x0)
        sigma = 1.4826 * float(np.median(np.abs(r0 - np.median(r0))))
        f_scale = max(2.0 * sigma, 1e-6)
        res = least_squares(fun, x0, bounds=(lower, upper), method="trf", loss=self.config.loss, f_scale=f_scale,
                            x_scale="jac", max_nfev=self.config.max_nfev)
        return res.x, bool(res.status > 0), str(res.message), int(res.nfev)


def _parameter_fit(p: FitParameter, value: float, std: float, sensitivity: float, status: str,
                   estimate: float = float("nan")) -> ParameterFit:
    value, std = float(value), float(std)
    half = Z95 * std
    at_bound = bool(np.isclose(value, p.lower) or np.isclose(value, p.upper))
    return ParameterFit(p.name, p.stage, p.base, value, std, (value - half, value + half), status,
                        sensitivity=float(sensitivity), at_bound=at_bound, estimate=estimate)


def _stream_rows(data: FitData, limit: int, seed: int) -> np.ndarray:
    """Whole streams (a replay needs time series), in a seeded order, until `limit` rows."""
    streams = np.unique(data.samples.stream)
    order = np.random.default_rng(seed).permutation(streams)
    rows: list[np.ndarray] = []
    total = 0
    for s in order:
        r = np.flatnonzero(data.samples.stream == s)
        if rows and total + len(r) > limit:
            continue
        rows.append(r)
        total += len(r)
    return np.sort(np.concatenate(rows))


def _bootstrap(parameters: list[ParameterFit], chosen: list[FitParameter], data: FitData, mf: MagicFormula,
               model: WheelModel, config: FitConfig, values: dict[str, float]) -> None:
    """Percentile 95 % CI of the fitted values over block-bootstrap refits (1 s blocks of the
    subsample; the steady stages, with the final set of fitted names and no freezing)."""
    from tqdm import tqdm

    fitted = {p.name for p in parameters if p.fitted and p.stage != "relaxation"}
    if not fitted:
        return
    rng = np.random.default_rng(config.seed + 1)
    base_rows = subsample(np.flatnonzero(data.steady), config.max_samples, config.seed)
    draws: dict[str, list[float]] = {name: [] for name in fitted}
    for _ in tqdm(range(config.bootstrap), desc="bootstrap (1 s blocks)", unit="resample",
                  disable=not config.progress):
        rows = base_rows[block_resample(data.block[base_rows], rng)]
        trial = dict(values)
        for stage, params in by_stage(p for p in chosen if p.name in fitted).items():
            job = _StageJob(stage, params, data, mf, model, config, "bootstrap", rows=rows)
            names = [p.name for p in params]
            fun = job.residual_function({k: v for k, v in trial.items() if k not in names}, names)
            x, _, _, _ = job._least_squares(fun, params, trial)
            trial.update(zip(names, map(float, x), strict=True))
        for name in draws:
            draws[name].append(trial[name])
    for p in parameters:
        if p.name in fitted:
            low, high = np.percentile(draws[p.name], [2.5, 97.5])
            p.ci = (float(low), float(high))
            p.method = f"block bootstrap ({config.bootstrap} resamples of 1 s blocks)"


def summary_rows(outcome: FitOutcome) -> list[dict[str, Any]]:
    """Plain rows of the parameter table (for JSON and the CLI)."""
    return [{"name": p.name, "stage": p.stage, "base": p.base, "value": p.value if p.fitted else p.base,
             "estimate": p.value, "std": p.std, "ci95": list(p.ci), "status": p.status, "method": p.method,
             "at_bound": p.at_bound, "sensitivity": p.sensitivity} for p in outcome.parameters]
