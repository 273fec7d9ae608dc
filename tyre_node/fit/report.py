"""The fit report: FITTED_report.md and PNGs next to the fitted .tir (as the training report).

Parameter table (base, fitted, 95 % CI, method, identifiability), correlations above 0.95, which
manoeuvres would identify what is left, the held-out table (RMSE, RMSE % of peak, R^2, max error
of base MF, refit MF, refit MF + fusion) and three plots: force versus slip with the data and both
curves at a few loads, residual histograms, and the friction ellipse. Angles in degrees on plots.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tyre_node.contract import FORCE_UNITS as UNITS
from tyre_node.fusion.features import fxfymz
from tyre_node.fusion.metrics import CHANNELS, compare_models
from tyre_node.physics.mf import MagicFormula
from tyre_node.tables import table

STYLE = {"base MF": ("tab:blue", "--"), "refit MF": ("tab:red", "-"), "refit MF + fusion": ("tab:green", "-.")}
MAX_POINTS = 6000


CAMBER_NAMES = frozenset("LKYC LKZC PDX3 PDY3 PKY3 PKY5 PKY6 PKY7 PVY3 PVY4 PEY3 PEY4 PEY5 QBZ4 QBZ5 QDZ3 QDZ4 "
                         "QDZ8 QDZ9 QHZ3 QHZ4".split())


def _hint(name: str, stage: str, reach: dict[str, float]) -> str:
    """Which manoeuvre would excite `name`, with the data's reach."""
    k, a, g = reach["kappa"], reach["alpha_deg"], reach["gamma_deg"]
    if name in ("LEX", "LCX") or name.startswith(("PEX", "PCX")):
        return f"no data beyond |κ| {k:.2f}: braking/traction past the Fx peak would identify {name}"
    if name in ("LEY", "LCY") or name.startswith(("PEY", "PCY")):
        return f"no data beyond |α| {a:.1f}°: cornering past the Fy peak would identify {name}"
    if name in CAMBER_NAMES:
        return f"camber only up to |γ| {g:.1f}°: camber sweeps would identify {name}"
    if name.startswith(("LH", "LV", "PH", "PV")):
        return f"{name} scales a shift that is zero or tiny in the base file: small-slip sweeps at several loads"
    if stage == "combined":
        return f"combined slip (braking or traction in a turn) would identify {name}"
    if name.endswith("2") or name in ("PKX3",):
        return f"load variation: sweeps at several loads would identify {name}"
    return f"more {stage} data (larger slips, several loads) would identify {name}"


def _reach(samples: Any) -> dict[str, float]:
    return {"kappa": float(np.max(np.abs(samples.relaxed[:, 0]))),
            "alpha_deg": float(np.degrees(np.max(np.abs(samples.relaxed[:, 1])))),
            "gamma_deg": float(np.degrees(np.max(np.abs(samples.op["gamma"]))))}


def _parameter_table(summary: dict[str, Any]) -> str:
    rows = []
    for p in summary["parameters"]:
        fitted = p["status"] == "fitted" or p["status"].startswith("forced")
        rows.append([p["name"], p["stage"], f"{p['base']:.6g}", f"{p['value']:.6g}" + ("" if fitted else " (base)"),
                     f"[{p['ci95'][0]:.6g}, {p['ci95'][1]:.6g}]" if fitted else "—", p["method"] if fitted else "—",
                     p["status"] + (", at a bound" if p["at_bound"] else "")])
    return table(["name", "stage", "base", "fitted", "95 % CI", "method", "identifiability"], rows)


def _metrics_table(metrics: dict[str, dict[str, Any]]) -> str:
    return table(["model", "channel", "RMSE", "RMSE % of peak", "R²", "max error"],
                 [[model, ch, f"{m.rmse:.2f} {UNITS[ch]}", f"{m.rmse_pct_peak:.2f}", f"{m.r2:.4f}",
                   f"{m.max_error:.1f} {UNITS[ch]}"] for model, per in metrics.items() for ch, m in per.items()])


def _load_bins(fz: np.ndarray, n: int = 3) -> list[tuple[float, float]]:
    edges = np.quantile(fz, np.linspace(0.0, 1.0, n + 1))
    return [(float(edges[i]), float(edges[i + 1])) for i in range(n)]


def _plot_slip(path: Path, samples: Any, reference: np.ndarray, base: MagicFormula, refit: MagicFormula) -> None:
    """Fx vs kappa' (|alpha'| < 1 deg) and Fy vs alpha' (|kappa'| < 0.01) on the most common road."""
    import matplotlib.pyplot as plt

    mu = samples.op["road_friction"]
    common = float(np.round(np.median(mu), 2))
    on_road = np.abs(mu - common) < 0.02
    kappa, alpha = samples.relaxed[:, 0], samples.relaxed[:, 1]
    fig, axes = plt.subplots(1, 2, figsize=(13, 5))
    for ax, ch, slip, pure, label in ((axes[0], 0, kappa, np.abs(alpha) < np.radians(1.0), "κ' (-)"),
                                      (axes[1], 1, alpha, np.abs(kappa) < 0.01, "α' (deg)")):
        rows = np.flatnonzero(on_road & pure)
        if rows.size == 0:
            ax.set_title("no pure-slip data")
            continue
        bins = _load_bins(samples.op["Fz"][rows])
        span = np.linspace(slip[rows].min(), slip[rows].max(), 200)
        kappa_s, alpha_s = (span, 0.0) if ch == 0 else (0.0, span)
        vx = float(np.median(samples.op["Vx"][rows]))
        for (lo, hi), colour in zip(bins, ("0.2", "0.45", "0.7"), strict=True):
            sel = rows[(samples.op["Fz"][rows] >= lo) & (samples.op["Fz"][rows] <= hi)][:MAX_POINTS]
            x = slip[sel] if ch == 0 else np.degrees(slip[sel])
            ax.scatter(x, reference[sel, ch], s=3, color=colour, alpha=0.5, label=f"data Fz {lo:.0f}-{hi:.0f} N")
            for name, mf in (("base MF", base), ("refit MF", refit)):
                r = mf.evaluate(np.full_like(span, 0.5 * (lo + hi)), kappa_s, alpha_s, Vx=vx, road_friction=common)
                c, ls = STYLE[name]
                ax.plot(span if ch == 0 else np.degrees(span), r.Fx if ch == 0 else r.Fy, color=c, ls=ls, lw=1.2,
                        label=name if lo == bins[0][0] else None)
        ax.set_xlabel(label)
        ax.set_ylabel(f"{'Fx' if ch == 0 else 'Fy'} (N)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"force vs relaxed slip, road mu scale {common:g}: data and both curves at the bins' mean load")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_residuals(path: Path, reference: np.ndarray, predictions: dict[str, np.ndarray], title: str) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for i, (ax, ch) in enumerate(zip(axes, CHANNELS, strict=True)):
        errors = {n: p[:, i] - reference[:, i] for n, p in predictions.items()}
        span = np.quantile(np.abs(np.concatenate(list(errors.values()))), 0.995)
        bins = np.linspace(-span, span, 80)
        for name, e in errors.items():
            c, _ = STYLE[name]
            label = f"{name} (RMSE {np.sqrt(np.mean(e ** 2)):.1f})"
            ax.hist(e, bins=bins, histtype="step", color=c, lw=1.3, label=label)
        ax.set_xlabel(f"{ch} error ({UNITS[ch]})")
        ax.set_yscale("log")
        ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_ellipse(path: Path, samples: Any, reference: np.ndarray, predictions: dict[str, np.ndarray]) -> None:
    import matplotlib.pyplot as plt

    load = np.maximum(samples.op["Fz"] * samples.op["road_friction"], 1.0)
    rows = np.linspace(0, len(load) - 1, min(len(load), MAX_POINTS)).astype(int)
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    ax.scatter(reference[rows, 1] / load[rows], reference[rows, 0] / load[rows], s=3, color="0.5", alpha=0.4,
               label="reference")
    for name, p in predictions.items():
        c, _ = STYLE[name]
        ax.scatter(p[rows, 1] / load[rows], p[rows, 0] / load[rows], s=2, color=c, alpha=0.4, label=name)
    ax.set_xlabel("Fy / (mu_road Fz)")
    ax.set_ylabel("Fx / (mu_road Fz)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("friction ellipse")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(output: Path, summary: dict[str, Any], outcome: Any, train: Any, model: Any, base: Any,
                 written: Any, held_out: tuple[dict, Any, dict] | None) -> Path:
    """Write FITTED_report.md and its PNGs; returns the markdown path."""
    from tyre_node.fit.data import node_forces

    output = Path(output)
    stem = output.with_suffix("")
    report = output.with_name(f"{output.stem}_report.md")
    reach = _reach(outcome.data.samples)
    base_mf, refit_mf = MagicFormula(base, model.use_mode), MagicFormula(written, model.use_mode)
    if held_out is not None:
        metrics, samples, predictions = held_out
        where = f"held-out (--val) bags, rows at |Vx| >= {summary['rows']['min_speed']:g} m/s"
    else:
        samples = train
        predictions = {"base MF": node_forces(model, base, train), "refit MF": node_forces(model, written, train)}
        metrics = compare_models(predictions, fxfymz(train.reference))
        where = "training bags (no --val given)"
    reference = fxfymz(samples.reference)
    _plot_slip(Path(f"{stem}_slip.png"), outcome.data.samples, outcome.data.reference, base_mf, refit_mf)
    _plot_residuals(Path(f"{stem}_residuals.png"), reference, predictions, f"residuals on the {where}")
    _plot_ellipse(Path(f"{stem}_ellipse.png"), samples, reference, predictions)
    held = [p for p in summary["parameters"] if p["status"] != "fitted"]  # held at base, or fitted only by --force
    pairs = [f"- {a} ~ {b}: {r:+.3f} ({s['name']})" for s in summary["stages"] for a, b, r in s["correlations"]]
    lines = [f"# tyre fit: {output.name}", "",
             f"{summary['tool']}, {summary['date']}. Base `{Path(summary['base']).name}` (FITTYP {summary['fittyp']}), "
             f"parameter set `{summary['params']}`, {summary['rows']['all']} training rows "
             f"({summary['rows']['fitted']} fitted: |Vx| >= {summary['rows']['min_speed']:g} m/s, within "
             f"{summary['rows']['transient_limit']:g} of steady slip). Converged: {summary['converged']}.", "",
             "## Parameters", "", _parameter_table(summary), "",
             "CI: cluster-robust Jacobian covariance over 1 s blocks (`jacobian`) or the block bootstrap.", "",
             "## Correlations above 0.95", "", "\n".join(pairs) or "none among the fitted values", "",
             "## What would identify the rest", "",
             (f"Without effect in this file (not in its MF version's equations, or scaling a coefficient that "
              f"is zero in it), so not fitted: {', '.join(summary['without_effect'])}.\n"
              if summary["without_effect"] else ""),
             "\n".join(f"- **{p['name']}** ({p['status']}): {_hint(p['name'], p['stage'], reach)}" for p in held)
             or "everything asked for was identified", "",
             f"## Accuracy on the {where}", "", _metrics_table(metrics), "",
             "All models through the node's evaluator (`physics.wheel.replay`, Magic Formula at the relaxed "
             "slips).", "",
             f"![force vs slip]({stem.name}_slip.png)", "", f"![residuals]({stem.name}_residuals.png)", "",
             f"![friction ellipse]({stem.name}_ellipse.png)", ""]
    report.write_text("\n".join(lines), encoding="utf-8")
    return report
