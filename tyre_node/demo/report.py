"""The demo's evaluation and report: offline metrics of a bag, the live-vs-offline table, plots, markdown.

`offline_evaluation(bags, checkpoint, profile)` is the trainer's evaluation applied to a bag the
trainer never saw: the bag's states replayed through the node's physics (`tyre_node.fusion.dataset
.load_bags`, the same code `tyre train` runs), then pacejka, brush, linear, sigmoid and the learned
fused (`tyre_node.fusion.train.baseline_predictions` with the checkpoint) compared with the
reference (`tyre_node.fusion.metrics.compare_models`), over all wheels and per wheel.

`comparison_rows(live, offline)` puts the node's live RMSE (its last /diagnostics, whose window
covers the whole held-out run) next to it. The node only serves pacejka, brush and the selected
fused method live, so linear and sigmoid have offline numbers only.
"""
from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from tyre_node.contract import BRUSH, FUSED, MODELS, PACEJKA
from tyre_node.demo.live import CHANNELS, DiagSample

OFFLINE_MODELS: tuple[str, ...] = (PACEJKA, BRUSH, "linear", "sigmoid", FUSED)
LIVE_MODELS: tuple[str, ...] = MODELS
UNITS = {"Fx": "N", "Fy": "N", "Mz": "N m"}
MODEL_COLOURS = {"pacejka": "tab:blue", "brush": "tab:orange", "fused": "tab:red"}


@dataclass
class OfflineResult:
    """RMSE per model and channel over all wheels, per wheel, and the full metrics (JSON-able)."""
    samples: int
    rmse: dict[str, dict[str, float]]
    rmse_by_wheel: dict[str, dict[str, dict[str, float]]]
    samples_by_wheel: dict[str, int]
    metrics: dict[str, Any]
    replay: dict[str, Any]
    table_markdown: str = ""


def offline_evaluation(bags: Sequence[Path], checkpoint: Path, profile: Path) -> OfflineResult:
    """Evaluate every model on `bags` with the trainer's replay and metrics (see module docstring)."""
    from tyre_node.core.profiles import node_physics
    from tyre_node.fusion.dataset import fxfymz, load_bags
    from tyre_node.fusion.inference import load_fusion
    from tyre_node.fusion.metrics import as_json, compare_models, metrics_table
    from tyre_node.fusion.train import baseline_predictions

    model, defaults, _tyre, _profile = node_physics(profile)
    samples, stats, _hashes = load_bags(bags, model, defaults)
    predictions = baseline_predictions(samples, load_fusion(checkpoint, model))
    reference = fxfymz(samples.reference)
    metrics = compare_models(predictions, reference)
    wheel_of_stream = np.array([name.rsplit("/", 1)[-1] for name in samples.streams])
    wheel = wheel_of_stream[samples.stream]
    by_wheel: dict[str, dict[str, dict[str, float]]] = {}
    counts: dict[str, int] = {}
    for w in sorted(set(wheel.tolist())):
        rows = wheel == w
        counts[w] = int(rows.sum())
        by_wheel[w] = {m: {c: _rmse(predictions[m][rows, i] - reference[rows, i]) for i, c in enumerate(CHANNELS)}
                       for m in OFFLINE_MODELS}
    return OfflineResult(
        samples=len(samples),
        rmse={m: {c: metrics[m][c].rmse for c in CHANNELS} for m in OFFLINE_MODELS},
        rmse_by_wheel=by_wheel, samples_by_wheel=counts, metrics=as_json(metrics), replay=stats.as_dict(),
        table_markdown=metrics_table({m: metrics[m] for m in OFFLINE_MODELS}))


def _rmse(err: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(err)))) if err.size else math.nan


@dataclass
class Row:
    model: str
    live: dict[str, float]
    offline: dict[str, float]

    def rel_diff(self, channel: str) -> float:
        live, off = self.live.get(channel, math.nan), self.offline[channel]
        return abs(live - off) / off if math.isfinite(live) and off > 0 else math.nan

    def max_rel_diff(self) -> float:
        """Largest relative live/offline difference over the channels (NaN when not served live)."""
        return max((d for d in map(self.rel_diff, CHANNELS) if math.isfinite(d)), default=math.nan)


def comparison_rows(live: DiagSample | None, offline: OfflineResult) -> list[Row]:
    rows = []
    for m in OFFLINE_MODELS:
        values = ({c: live.combined_rmse(m, c) for c in CHANNELS} if live is not None and m in LIVE_MODELS
                  else {c: math.nan for c in CHANNELS})
        rows.append(Row(m, values, offline.rmse[m]))
    return rows


def _num(value: float, digits: int = 1) -> str:
    return f"{value:.{digits}f}" if math.isfinite(value) else "n/a"


def comparison_text(rows: Sequence[Row], fused_label: str) -> str:
    """Fixed-width table for the terminal."""
    head = (f"{'model':<18}| {'live (node /diagnostics)':^26} | {'offline (trainer replay)':^26} | max rel. diff\n"
            f"{'':<18}| {'Fx N':>8} {'Fy N':>8} {'Mz Nm':>8} | {'Fx N':>8} {'Fy N':>8} {'Mz Nm':>8} |")
    lines = [head, "-" * len(head.splitlines()[0])]
    for r in rows:
        name = f"fused ({fused_label})" if r.model == "fused" else r.model
        diff = r.max_rel_diff()
        live = " ".join(f"{_num(r.live[c], 1 if c != 'Mz' else 2):>8}" for c in CHANNELS)
        off = " ".join(f"{_num(r.offline[c], 1 if c != 'Mz' else 2):>8}" for c in CHANNELS)
        note = f"{100 * diff:.2f} %" if math.isfinite(diff) else "not served live"
        lines.append(f"{name:<18}| {live} | {off} | {note}")
    return "\n".join(lines)


def comparison_markdown(rows: Sequence[Row], fused_label: str) -> str:
    lines = ["| model | live Fx [N] | live Fy [N] | live Mz [N m] | offline Fx [N] | offline Fy [N] | "
             "offline Mz [N m] | max rel. diff |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        name = f"fused ({fused_label})" if r.model == "fused" else r.model
        diff = r.max_rel_diff()
        note = f"{100 * diff:.2f} %" if math.isfinite(diff) else "not served live"
        lines.append(f"| {name} | " + " | ".join(_num(r.live[c], 2) for c in CHANNELS) + " | "
                     + " | ".join(_num(r.offline[c], 2) for c in CHANNELS) + f" | {note} |")
    return "\n".join(lines)


def per_wheel_markdown(live: DiagSample | None, offline: OfflineResult) -> str:
    lines = ["| wheel | model | live pairs | offline samples | live Fx / Fy / Mz | offline Fx / Fy / Mz |",
             "|---|---|---:|---:|---|---|"]
    for w, per_model in offline.rmse_by_wheel.items():
        wd = live.wheels.get(w) if live is not None else None
        for m in LIVE_MODELS:
            lv = " / ".join(_num(wd.rmse[m][c], 2) for c in CHANNELS) if wd else "n/a"
            ov = " / ".join(_num(per_model[m][c], 2) for c in CHANNELS)
            lines.append(f"| {w} | {m} | {wd.window if wd else 0} | {offline.samples_by_wheel[w]} | {lv} | {ov} |")
    return "\n".join(lines)


def headline(rows: Sequence[Row], legs: str) -> str:
    """One sentence: the learned fusion's held-out RMSE against the best single model and blend."""
    by = {r.model: r.offline for r in rows}
    parts = []
    for c in CHANNELS:
        best_single = min(by["pacejka"][c], by["brush"][c])
        best_blend = min(by["linear"][c], by["sigmoid"][c])
        parts.append(f"{c} {by['fused'][c]:.1f} {UNITS[c]} ({by['fused'][c] / best_single:.2f} x the better of "
                     f"pacejka/brush, {by['fused'][c] / best_blend:.2f} x the better blend)")
    return f"**Held out ({legs}), learned fusion RMSE:** " + "; ".join(parts) + "."


def max_live_offline_diff(rows: Sequence[Row]) -> float:
    """Largest relative difference, over the models served live and the three channels."""
    diffs = [r.max_rel_diff() for r in rows if r.model in LIVE_MODELS]
    return max((d for d in diffs if math.isfinite(d)), default=math.nan)


# ------------------------------------------------------------------------------------------ plots
def plot_live_error(path: Path, history: Sequence[DiagSample], title: str,
                    legs: Sequence[tuple[str, float, float]] = (), window_note: str = "") -> Path | None:
    """Live 4-wheel RMSE of pacejka, brush, fused over sim time, one panel per channel."""
    end = max((t1 for _, _, t1 in legs), default=math.inf) + 1.0  # drop the points of the idle tail
    points = [d for d in history if d.wheels and d.stamp_s <= end]
    if not points:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t = np.array([d.stamp_s for d in points])
    fig, axes = plt.subplots(len(CHANNELS), 1, figsize=(9.0, 7.5), sharex=True)
    for ax, channel in zip(axes, CHANNELS, strict=True):
        for m in LIVE_MODELS:
            label = f"fused ({points[-1].fusion_method})" if m == "fused" else m
            ax.plot(t, [d.combined_rmse(m, channel) for d in points], marker=".", ms=3, lw=1.2,
                    color=MODEL_COLOURS[m], label=label)
        for k, (name, t0, t1) in enumerate(legs):
            ax.axvspan(t0, t1, color="0.9" if k % 2 == 0 else "0.96", zorder=0)
            if channel == CHANNELS[0]:
                ax.text(0.5 * (t0 + t1), 1.0, name, transform=ax.get_xaxis_transform(), ha="center",
                        va="bottom", fontsize=7)
        ax.set_ylabel(f"{channel} RMSE [{UNITS[channel]}]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper left")
    axes[-1].set_xlabel("simulation time [s]")
    fig.suptitle(f"{title}\n{window_note}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------------------ markdown
@dataclass
class ReportData:
    """Everything the report folder's README.md says; filled in stage by stage."""
    out: Path
    started: str = field(default_factory=lambda: _dt.datetime.now().strftime("%Y-%m-%d %H:%M:%S"))
    settings: dict[str, Any] = field(default_factory=dict)
    stage_seconds: dict[str, float] = field(default_factory=dict)
    sections: list[tuple[str, str]] = field(default_factory=list)
    failed: str = ""
    headline: str = ""

    def add(self, title: str, body: str) -> None:
        self.sections.append((title, body))


def write_markdown(data: ReportData) -> Path:
    lines = ["# tyre_node demo report", "", f"Run started {data.started}; " +
             ("**FAILED: " + data.failed + "**" if data.failed else "all stages passed") + ".", ""]
    if data.headline:
        lines += [data.headline, ""]
    lines += ["| setting | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in data.settings.items()]
    lines += ["", "## Wall time per stage", "", "| stage | seconds |", "|---|---:|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in data.stage_seconds.items()]
    lines.append(f"| **total** | **{sum(data.stage_seconds.values()):.1f}** |")
    for title, body in data.sections:
        lines += ["", f"## {title}", "", body]
    path = data.out / "README.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def legs_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    lines = ["| leg | sim start [s] | samples | published | paced late |", "|---|---:|---:|---:|---:|"]
    lines += [f"| {r['label']} | {r['start_s']:.2f} | {r['samples']} | {r['published']} | {r['late']} |" for r in rows]
    return "\n".join(lines)
