"""The training report: `report.md` and PNGs written next to the checkpoint.

On the held-out data: the metrics table of pacejka, brush, linear, sigmoid and fused (RMSE, RMSE %
of peak, R^2, max error, the restricted dissertation metric), the acceptance ratios (fused RMSE
over the best single model's and over each blend's, Fx and Fy), a transient manoeuvre over time,
error histograms and force-vs-slip scatter, plus the training curve. Angles in degrees on plots.
A reference channel the data did not measure (`channels.py`) is shown as "unmeasured" in the tables,
left out of the ratios and the plots' reference, and listed with the reason it was left out.
"""
from __future__ import annotations

import datetime as _dt
from pathlib import Path
from typing import Any

import numpy as np

from tyre_node import contract
from tyre_node.fusion.channels import blank_unmeasured
from tyre_node.fusion.features import fxfymz
from tyre_node.fusion.metrics import CHANNELS, metrics_table

MODEL_STYLE = {  # colour, line width, line style
    "pacejka": ("tab:blue", 1.0, "-"), "brush": ("tab:orange", 1.0, "-"),
    "linear": ("tab:green", 0.8, "--"), "sigmoid": ("tab:purple", 0.8, ":"), "fused": ("tab:red", 1.6, "-"),
}
SCATTER_POINTS = 4000


def acceptance_ratios(metrics: dict[str, dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Per measured force channel: fused RMSE / best single model's, / linear's, / sigmoid's."""
    out = {}
    for ch in ("Fx", "Fy"):
        fused = metrics["fused"][ch]["rmse"]
        if fused is None:  # unmeasured: nothing to compare with
            continue
        best = min(metrics["pacejka"][ch]["rmse"], metrics["brush"][ch]["rmse"])
        out[ch] = {"vs_best_single": fused / best, "vs_linear": fused / metrics["linear"][ch]["rmse"],
                   "vs_sigmoid": fused / metrics["sigmoid"][ch]["rmse"]}
    return out


def _transient_stream(samples: Any) -> np.ndarray:
    """Row indices of the held-out stream with the most lateral force variation (time-ordered)."""
    fy = samples.pacejka[:, 1]  # the MF's: the reference's Fy may be unmeasured
    streams = [np.flatnonzero(samples.stream == s) for s in np.unique(samples.stream)]
    if not streams:
        raise ValueError("no held-out samples to plot")
    best = max(streams, key=lambda rows: float(np.var(fy[rows])))   # the first of equal variances
    return best[np.argsort(samples.stamp_ns[best], kind="stable")]


def _plot_transient(path: Path, samples: Any, reference: np.ndarray, predictions: dict[str, np.ndarray]) -> str:
    import matplotlib.pyplot as plt

    rows = _transient_stream(samples)
    t = (samples.stamp_ns[rows] - samples.stamp_ns[rows][0]) * 1e-9
    ref = reference[rows]
    fig, axes = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    for i, (ax, ch) in enumerate(zip(axes, CHANNELS, strict=True)):
        ax.plot(t, ref[:, i], color="0.55", lw=2.5, label="reference (plant, with sensor noise)")
        for name, pred in predictions.items():
            c, lw, ls = MODEL_STYLE[name]
            ax.plot(t, pred[rows, i], color=c, lw=lw, ls=ls, label=name)
        ax.set_ylabel(f"{ch} ({contract.FORCE_UNITS[ch]})")
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=3, fontsize=8, loc="best")
    axes[0].set_title(f"held-out transient: {samples.streams[int(samples.stream[rows[0]])]}")
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return samples.streams[int(samples.stream[rows[0]])]


def _plot_histograms(path: Path, reference: np.ndarray, predictions: dict[str, np.ndarray]) -> None:
    import matplotlib.pyplot as plt

    measured = ~np.isnan(reference)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for i, (ax, ch) in enumerate(zip(axes, CHANNELS, strict=True)):
        if not measured[:, i].any():
            ax.text(0.5, 0.5, f"{ch}: unmeasured in the reference", ha="center", transform=ax.transAxes)
            continue
        errors = {n: p[measured[:, i], i] - reference[measured[:, i], i] for n, p in predictions.items()}
        lim = max(max(np.quantile(np.abs(e), 0.995) for e in errors.values()), 1e-9)
        bins = np.linspace(-lim, lim, 81)
        for name, e in errors.items():
            c, lw, ls = MODEL_STYLE[name]
            ax.hist(e, bins=bins, histtype="step", color=c, lw=lw + 0.4, ls=ls, label=name)
        ax.set_yscale("log")
        ax.set_xlabel(f"{ch} error, model - reference ({contract.FORCE_UNITS[ch]})")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("samples")
    axes[0].legend(fontsize=8)
    fig.suptitle("error histograms on held-out data")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_scatter(path: Path, samples: Any, reference: np.ndarray, predictions: dict[str, np.ndarray]) -> None:
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(0)
    pick = rng.choice(len(samples), size=min(SCATTER_POINTS, len(samples)), replace=False)
    slips = (("kappa", "slip ratio κ (-)", 1.0, 0), ("alpha", "slip angle α (deg)", 180 / np.pi, 1))
    fig, axes = plt.subplots(1, 2, figsize=(13, 5))
    for ax, (key, label, factor, col) in zip(axes, slips, strict=True):
        x = samples.op[key][pick] * factor
        ax.scatter(x, reference[pick, col], s=4, color="0.5", label="reference", alpha=0.5)
        for name in contract.MODELS:
            ax.scatter(x, predictions[name][pick, col], s=2, color=MODEL_STYLE[name][0], label=name, alpha=0.5)
        ax.set_xlabel(label)
        ax.set_ylabel(f"{CHANNELS[col]} (N)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, markerscale=3)
    fig.suptitle("force vs slip on held-out data (combined slip, all loads and friction levels)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_training(path: Path, history: list[dict[str, float]], best_epoch: int) -> None:
    import matplotlib.pyplot as plt

    epochs = [h["epoch"] for h in history]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogy(epochs, [h["train_loss"] for h in history], label="training")
    ax.semilogy(epochs, [h["val_loss"] for h in history], label="early-stopping validation")
    ax.axvline(best_epoch, color="k", ls=":", label=f"best epoch {best_epoch}")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (MSE / mean square of reference, summed over Fx, Fy, Mz)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(outcome: Any, info: dict[str, Any]) -> Path:
    """Write report.md and its PNGs into the checkpoint's folder; returns the report path."""
    import matplotlib

    matplotlib.use("Agg")
    folder = outcome.checkpoint.parent
    stem = outcome.checkpoint.stem
    figures = {"transient": folder / f"{stem}_transient.png", "histograms": folder / f"{stem}_errors.png",
               "scatter": folder / f"{stem}_scatter.png", "training": folder / f"{stem}_training.png"}
    reference = blank_unmeasured(fxfymz(outcome.held_out.reference), outcome.channels.unmeasured)
    stream = _plot_transient(figures["transient"], outcome.held_out, reference, outcome.predictions)
    _plot_histograms(figures["histograms"], reference, outcome.predictions)
    _plot_scatter(figures["scatter"], outcome.held_out, reference, outcome.predictions)
    _plot_training(figures["training"], outcome.result.history, outcome.result.best_epoch)
    ratios = acceptance_ratios(outcome.metrics)
    training = info["training"]
    lines = [
        f"# Fusion training report: `{outcome.checkpoint.name}`",
        "",
        f"Written {_dt.datetime.now(_dt.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')} by tyre_node "
        f"{info['versions']['tyre_node']} (torch {info['versions']['torch']}). Tyre `{info['tyre']['name']}` "
        f"(sha256 {info['tyre']['sha256'][:12]}...).",
        "",
        "## Held-out evaluation",
        "",
        f"Data: {outcome.held_out_label}; {len(outcome.held_out)} wheel samples. "
        "Every model is compared with the same reference force (the plant's, including its sensor noise).",
        "",
        metrics_table(outcome.metrics),
        "",
        *_unmeasured_lines(outcome.channels),
        "## Acceptance (issue 6): fused RMSE <= 0.5 x the best single model's, and below both blends",
        "",
        "| channel | fused / best of (pacejka, brush) | fused / linear | fused / sigmoid | pass |",
        "|---|---:|---:|---:|---|",
    ]
    for ch, r in ratios.items():
        ok = r["vs_best_single"] <= 0.5 and r["vs_linear"] < 1 and r["vs_sigmoid"] < 1
        lines.append(f"| {ch} | {r['vs_best_single']:.3f} | {r['vs_linear']:.3f} | {r['vs_sigmoid']:.3f} | "
                     f"{'yes' if ok else 'NO'} |")
    lines += ["", *_uncertainty_lines(info.get("uncertainty"))]
    replay = training["replay"]
    lines += [
        "",
        "## Figures",
        "",
        f"![transient]({figures['transient'].name})  \nHeld-out stream `{stream}` over time.",
        "",
        f"![errors]({figures['histograms'].name})",
        "",
        f"![scatter]({figures['scatter'].name})",
        "",
        f"![training]({figures['training'].name})",
        "",
        "## Training",
        "",
        f"- seed {training['seed']}, {training['samples_fit']} samples fitted, {training['samples_early_stopping']} "
        f"for early stopping (whole {1.0:g} s blocks); best epoch {training['best_epoch']} of "
        f"{training['epochs_run']}; {training['seconds']} s on {training['device']} x {training['world_size']} "
        "process(es).",
        f"- replay of the training bags: {replay['train']}",
        f"- replay of the evaluation bags: {replay['eval']}",
        f"- guard: |(Fx, Fy)| <= {info['guard']['force_bound']:.3f} * S and |Mz| <= "
        f"{info['guard']['moment_bound']:.4f} * S * R0, with S = max(road_friction * Fz, 1 N).",
        "- training bags: " + ", ".join(f"`{Path(b['path']).name}` ({b['sha256'][:12]}...)" for b in training["bags"]),
        "- evaluation bags: " + (", ".join(f"`{Path(b['path']).name}` ({b['sha256'][:12]}...)"
                                            for b in training["eval_bags"]) or "none"),
        "",
    ]
    report = folder / ("report.md" if stem == "default" or not (folder / "report.md").exists()
                       or _report_owner(folder / "report.md") == outcome.checkpoint.name else f"{stem}_report.md")
    report.write_text("\n".join(lines), encoding="utf-8")
    return report


def _uncertainty_lines(uncertainty: dict[str, Any] | None) -> list[str]:
    """The held-out coverage table of force/fused_std."""
    if not uncertainty:
        return []
    k = uncertainty["sigmas"]
    lines = [f"## Uncertainty (force/fused_std): reference within +-{k:g} sigma, on the same held-out data",
             "",
             f"{uncertainty['members']} ensemble members; {uncertainty['method']}. Goal: 90-98 % per channel "
             "(95.4 % for a calibrated Gaussian).",
             "",
             "| channel | coverage | RMS sigma | RMS residual | a (spread scale) | b (floor) |",
             "|---|---:|---:|---:|---:|---:|"]
    for ch, c in uncertainty["channels"].items():
        unit = contract.WRENCH_UNITS[ch]   # every wrench channel, not only FORCE_CHANNELS
        lines.append(f"| {ch} | {100 * c['coverage']:.1f} % | {c['rms_std']:.1f} {unit} | "
                     f"{c['rms_residual']:.1f} {unit} | {c['a']:.2f} | {c['b']:.1f} {unit} |")
    return lines


def _unmeasured_lines(plan: Any) -> list[str]:
    """The report's note on reference channels the training data did not measure (empty if none)."""
    if not plan.unmeasured:
        return []
    return ["**Unmeasured reference channels:** " + "; ".join(f"{ch} ({plan.reasons[ch]})" for ch in plan.unmeasured)
            + ". They are left out of the loss and the metrics; the fused force is the Magic Formula's for them "
            "(the checkpoint marks them, header metadata `unmeasured`).", ""]


def _report_owner(report: Path) -> str:
    """The checkpoint name a report.md was written for (from its title line)."""
    try:
        first = report.read_text(encoding="utf-8").splitlines()[0]
    except (OSError, IndexError):
        return ""
    return first.split("`")[1] if first.count("`") >= 2 else ""
