"""The demo's evaluation and report: the offline replay of a bag, the comparison rows and tables
(`tyre_node.tables.table`), the live-error plot and the report folder's README.md.

`offline_evaluation` is the trainer's evaluation applied to a bag the trainer never saw: the bag's
states replayed through the node's physics (`fusion.dataset.load_bags`, the code `tyre train` runs),
then every model compared with the reference (`fusion.train.baseline_predictions`,
`fusion.metrics.compare_models`), over all wheels and per wheel. A `Row` sets the node's live RMSE
(its last /diagnostics) beside it; the node serves only pacejka, brush and the selected fused method
live, so linear and sigmoid have offline numbers only.
"""
from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from tyre_node.contract import BRUSH, FUSED, MODELS, PACEJKA
from tyre_node.contract import FORCE_UNITS as UNITS
from tyre_node.demo.live import CHANNELS, DiagSample
from tyre_node.tables import table

OFFLINE_MODELS: tuple[str, ...] = (PACEJKA, BRUSH, "linear", "sigmoid", FUSED)
MODEL_COLOURS = {"pacejka": "tab:blue", "brush": "tab:orange", "fused": "tab:red"}


def replay(bags: Sequence[Path], profile: Path, tir: Path | None = None) -> tuple[Any, Any, Any]:
    """(samples, replay stats, the node's wheel model) of `bags` through the physics the node serves
    with `profile` (and `tir` in place of its pacejka.tir_file)."""
    from tyre_node.core.profiles import node_physics
    from tyre_node.fusion.dataset import load_bags

    model, rules, _tyre, _profile = node_physics(profile, tir)
    samples, stats, _hashes = load_bags(bags, model, rules)
    return samples, stats, model


def rmse(err: np.ndarray) -> dict[str, float]:
    """RMSE per channel of (N, 3) Fx, Fy, Mz errors."""
    return {c: float(np.sqrt(np.mean(np.square(err[:, i])))) if len(err) else math.nan
            for i, c in enumerate(CHANNELS)}


@dataclass
class OfflineResult:
    """RMSE per model and channel over all wheels, per wheel, and the full metrics (JSON-able)."""
    samples: int
    rmse: dict[str, dict[str, float]]
    rmse_by_wheel: dict[str, dict[str, dict[str, float]]]
    samples_by_wheel: dict[str, int]
    metrics: dict[str, Any]
    replay: dict[str, Any]
    table_markdown: str


def offline_evaluation(bags: Sequence[Path], checkpoint: Path, profile: Path) -> OfflineResult:
    """Evaluate every model on `bags` with the trainer's replay and metrics (see the module docstring)."""
    from tyre_node.fusion.dataset import with_fusion_slips
    from tyre_node.fusion.features import fxfymz
    from tyre_node.fusion.inference import load_fusion
    from tyre_node.fusion.metrics import as_json, compare_models, metrics_table
    from tyre_node.fusion.train import baseline_predictions

    samples, stats, model = replay(bags, profile)
    fusion = load_fusion(checkpoint, model)
    samples = with_fusion_slips(samples, fusion.fusion_model)  # its fused path's slips, as the node carries them
    predictions = baseline_predictions(samples, fusion)
    reference = fxfymz(samples.reference)
    metrics = compare_models(predictions, reference)   # the models of OFFLINE_MODELS, in that order
    wheel = np.array([name.rsplit("/", 1)[-1] for name in samples.streams])[samples.stream]
    wheels = sorted(set(wheel.tolist()))
    return OfflineResult(
        samples=len(samples), rmse={m: {c: metrics[m][c].rmse for c in CHANNELS} for m in OFFLINE_MODELS},
        rmse_by_wheel={w: {m: rmse(predictions[m][wheel == w] - reference[wheel == w]) for m in OFFLINE_MODELS}
                       for w in wheels},
        samples_by_wheel={w: int((wheel == w).sum()) for w in wheels},
        metrics=as_json(metrics), replay=stats.as_dict(), table_markdown=metrics_table(as_json(metrics)))


@dataclass
class Row:
    """One model of a comparison table: RMSE per channel live (the node's /diagnostics, None or NaN
    when not served live), offline (the replay) and, in stage 7, `tyre fit`'s held-out table."""
    label: str
    live: Mapping[str, float] | None
    offline: Mapping[str, float] | None
    fit_table: Mapping[str, float] | None = None

    def rel_diff(self) -> float:
        """Largest relative live/offline difference over the channels (NaN without both)."""
        if self.live is None or self.offline is None:
            return math.nan
        diffs = [abs(self.live[c] - self.offline[c]) / self.offline[c] for c in CHANNELS
                 if math.isfinite(self.live[c]) and self.offline[c] > 0]
        return max(diffs, default=math.nan)


def comparison_rows(live: DiagSample, offline: OfflineResult) -> list[Row]:
    """Stage 6's rows, one per model of `OFFLINE_MODELS` (in that order)."""
    return [Row("fused (learned)" if m == FUSED else m,
                {c: live.combined_rmse(m, c) if m in MODELS else math.nan for c in CHANNELS}, offline.rmse[m])
            for m in OFFLINE_MODELS]


def _num(value: float | None, digits: int, missing: str = "n/a") -> str:
    return f"{value:.{digits}f}" if value is not None and math.isfinite(value) else missing


def _cells(values: Mapping[str, float] | None, digits: int, missing: str) -> list[str]:
    return [_num(None if values is None else values[c], max(digits, 2) if c == "Mz" else digits, missing)
            for c in CHANNELS]


def rows_table(rows: Sequence[Row], markdown: bool) -> str:
    """Stage 6's and 7's comparison tables (stage 7's rows have a `tyre fit` column)."""
    fit = any(r.fit_table is not None for r in rows)
    digits, missing = 2 if markdown else 1, "-" if fit else "n/a"
    columns = [("live", "live"), ("offline", "offline"), *([("fit_table", "tyre fit")] if fit else [])]
    header = ["model", *(f"{name} {c} [{UNITS[c]}]" for _, name in columns for c in CHANNELS), "live/offline"]
    body = []
    for r in rows:
        diff = r.rel_diff()
        note = f"{100 * diff:.3f} %" if math.isfinite(diff) else ("not served live" if r.live is not None else "-")
        body.append([r.label, *(cell for attr, _ in columns for cell in _cells(getattr(r, attr), digits, missing)),
                     note])
    return table(header, body, markdown)


def per_wheel_markdown(live: DiagSample, offline: OfflineResult) -> str:
    body = []
    for w, per_model in offline.rmse_by_wheel.items():
        for m in MODELS:
            lv = " / ".join(_num(live.rmse(w, m, c), 2) for c in CHANNELS) if w in live.wheels else "n/a"
            body.append([w, m, str(live.window(w) if w in live.wheels else 0), str(offline.samples_by_wheel[w]), lv,
                         " / ".join(_num(per_model[m][c], 2) for c in CHANNELS)])
    return table(["wheel", "model", "live pairs", "offline samples", "live Fx / Fy / Mz", "offline Fx / Fy / Mz"],
                 body)


def headline(rows: Sequence[Row], legs: str) -> str:
    """One sentence: the learned fusion's held-out RMSE against the best single model and blend."""
    by = {m: r.offline for m, r in zip(OFFLINE_MODELS, rows, strict=True)}
    parts = []
    for c in CHANNELS:
        fused = by["fused"][c]
        parts.append(f"{c} {fused:.1f} {UNITS[c]} ({fused / min(by['pacejka'][c], by['brush'][c]):.2f} x the better "
                     f"of pacejka/brush, {fused / min(by['linear'][c], by['sigmoid'][c]):.2f} x the better blend)")
    return f"**Held out ({legs}), learned fusion RMSE:** " + "; ".join(parts) + "."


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
        for m in MODELS:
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

    def add(self, title: str, *lines: str) -> None:
        self.sections.append((title, "\n".join(lines)))

    def write(self) -> Path:
        lines = ["# tyre_node demo report", "", f"Run started {self.started}; " +
                 ("**FAILED: " + self.failed + "**" if self.failed else "all stages passed") + ".", ""]
        if self.headline:
            lines += [self.headline, ""]
        lines += [table(["setting", "value"], [[k, str(v)] for k, v in self.settings.items()]), "",
                  "## Wall time per stage", "",
                  table(["stage", "seconds"], [*([k, f"{v:.1f}"] for k, v in self.stage_seconds.items()),
                                               ["**total**", f"**{sum(self.stage_seconds.values()):.1f}**"]])]
        for title, body in self.sections:
            lines += ["", f"## {title}", "", body]
        path = self.out / "README.md"
        path.write_text("\n".join(lines) + "\n", encoding="utf-8")
        return path
