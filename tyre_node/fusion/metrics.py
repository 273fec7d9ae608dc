"""Honest metrics per channel (Fx, Fy, Mz) of a model against the reference.

- RMSE (N or N*m), RMSE as % of the peak |reference| of the evaluated set, R^2 = 1 - SS_res/SS_tot
  (SS_tot about the reference mean; NaN when the reference is constant), maximum |error|.
- The dissertation's "accuracy" 1 - |err|/|actual| is meaningless near zero force (it explodes as
  actual -> 0), so it is reported only over samples with |actual| > 5 % of peak, as a mean in %, and
  always labelled with that restriction (`DISSERTATION_LABEL`), with the count of samples it used.
- A NaN in the reference is an unmeasured sample (`channels.py`): it is left out of that channel's
  metrics. A channel with no measured sample has NaN metrics and `samples` 0 (JSON: null, "unmeasured").
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Mapping

import numpy as np

from tyre_node.contract import FORCE_CHANNELS, FORCE_UNITS

CHANNELS: tuple[str, ...] = FORCE_CHANNELS
DISSERTATION_THRESHOLD = 0.05
DISSERTATION_LABEL = "dissertation accuracy 1-|err|/|actual| (%), only |actual| > 5 % of peak"


@dataclass(frozen=True)
class ChannelMetrics:
    rmse: float
    rmse_pct_peak: float
    r2: float
    max_error: float
    dissertation_accuracy_pct: float
    dissertation_samples: int
    samples: int


UNMEASURED = ChannelMetrics(rmse=float("nan"), rmse_pct_peak=float("nan"), r2=float("nan"), max_error=float("nan"),
                            dissertation_accuracy_pct=float("nan"), dissertation_samples=0, samples=0)


def channel_metrics(predicted: np.ndarray, actual: np.ndarray) -> ChannelMetrics:
    """Metrics of one channel; both arrays (N,), N >= 1. Samples whose `actual` is NaN (unmeasured)
    are left out; with none left the result is `UNMEASURED`."""
    pred = np.asarray(predicted, float).ravel()
    act = np.asarray(actual, float).ravel()
    if pred.shape != act.shape or pred.size == 0:
        raise ValueError(f"need two equal, non-empty arrays, got {pred.shape} and {act.shape}")
    measured = ~np.isnan(act)
    if not measured.any():
        return UNMEASURED
    pred, act = pred[measured], act[measured]
    err = pred - act
    rmse = float(np.sqrt(np.mean(err ** 2)))
    peak = float(np.max(np.abs(act)))
    ss_tot = float(np.sum((act - act.mean()) ** 2))
    r2 = 1.0 - float(np.sum(err ** 2)) / ss_tot if ss_tot > 0 else float("nan")
    used = np.abs(act) > DISSERTATION_THRESHOLD * peak
    accuracy = float(100.0 * np.mean(1.0 - np.abs(err[used]) / np.abs(act[used]))) if used.any() else float("nan")
    return ChannelMetrics(rmse=rmse, rmse_pct_peak=100.0 * rmse / peak if peak > 0 else float("nan"), r2=r2,
                          max_error=float(np.max(np.abs(err))), dissertation_accuracy_pct=accuracy,
                          dissertation_samples=int(used.sum()), samples=int(act.size))


def model_metrics(predicted: np.ndarray, actual: np.ndarray) -> dict[str, ChannelMetrics]:
    """Per channel, for (N, 3) arrays of (Fx, Fy, Mz)."""
    pred, act = np.asarray(predicted, float), np.asarray(actual, float)
    return {ch: channel_metrics(pred[:, i], act[:, i]) for i, ch in enumerate(CHANNELS)}


def compare_models(predictions: Mapping[str, np.ndarray], actual: np.ndarray) -> dict[str, dict[str, ChannelMetrics]]:
    """{model: {channel: metrics}} for several models' (N, 3) predictions of the same reference."""
    return {name: model_metrics(pred, actual) for name, pred in predictions.items()}


def metrics_table(results: Mapping[str, Mapping[str, Mapping[str, float | None]]]) -> str:
    """A Markdown table, one row per model and channel, of `as_json`'s form (None: undefined)."""
    lines = ["| model | channel | RMSE | RMSE % of peak | R² | max error | diss. accuracy* (%) |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for model, per_channel in results.items():
        for ch, m in per_channel.items():
            unit = FORCE_UNITS[ch]
            if m["rmse"] is None:
                lines.append(f"| {model} | {ch} | unmeasured | | | | |")
                continue
            r2 = "n/a" if m["r2"] is None else f"{m['r2']:.4f}"
            acc = "n/a" if m["dissertation_accuracy_pct"] is None else f"{m['dissertation_accuracy_pct']:.1f}"
            lines.append(f"| {model} | {ch} | {m['rmse']:.1f} {unit} | {m['rmse_pct_peak']:.2f} | {r2} | "
                         f"{m['max_error']:.1f} {unit} | {acc} |")
    lines.append(f"\n\\* {DISSERTATION_LABEL}.")
    return "\n".join(lines)


def as_json(results: Mapping[str, Mapping[str, ChannelMetrics]]) -> dict[str, dict[str, dict[str, float | int | None]]]:
    """Plain dicts for JSON; NaN (undefined R^2 or restricted accuracy) becomes None."""
    def clean(d: dict) -> dict:
        return {k: (None if isinstance(v, float) and v != v else v) for k, v in d.items()}
    return {model: {ch: clean(asdict(m)) for ch, m in per.items()} for model, per in results.items()}
