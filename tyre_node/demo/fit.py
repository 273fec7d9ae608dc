"""The demo's stage *fit*: refit the Magic Formula on the training bags and switch the node to it.

1. `tyre fit` (a child process, its progress shows) on the bags of stage 3, with the held-out bag of
   stage 6 as `--val`: the `scaling` preset, at most `FIT_MAX_SAMPLES` residual rows per stage, so
   it takes well under a minute. It writes `fit/fitted.tir`, its JSON and its report, and the demo
   writes `fit/refit_profile.yaml`, a profile naming the fitted file (what `tyre train --profile`
   takes to train a fusion on top of the refit).
2. A fresh node on the default profile, switched AT RUN TIME by SetParameters to the fitted file
   (`fusion.method` pacejka first: the stage-4 checkpoint corrects the base tyre and the node
   refuses it with another one; `pacejka.transient` true: the slips the fit was made at; then
   `pacejka.tir_file`), confirmed by GetParameters, /diagnostics and the recording's provenance.
3. The held-out legs driven again; the node's live RMSE of its Magic Formula (the refit) next to
   the offline replay of the same recording through the refit profile (they must agree within
   `LIVE_OFFLINE_TOLERANCE`), and the base MF and fused rows of stage 6, and `tyre fit`'s own
   held-out table (rows at |Vx| >= 5 m/s), side by side.
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from tyre_node.contract import FUSED, PACEJKA
from tyre_node.demo.live import CHANNELS
from tyre_node.demo.main import (
    LIVE_OFFLINE_TOLERANCE,
    NODE_FQN,
    DemoError,
    Settings,
    drive_held_out,
    live_offline_agreement,
    print_indented,
    run_tool,
    sha256_of,
    start_node,
    switch_parameters,
)

FIT_PRESET = "scaling"
FIT_MAX_SAMPLES = 20_000         # residual rows per stage (the bench: ~linear in it)
QUICK_FIT_MAX_SAMPLES = 3_000
REFIT_PROFILE = """\
# Written by `tyre demo` (stage fit): the default profile with the refit tyre. Train a fusion on
# top of the refit with `tyre train BAGS --profile {name}` (relative names resolve against this
# folder; every other parameter is the built-in default).
/**:
  ros__parameters:
    pacejka.tir_file: "{tir}"
    pacejka.transient: true           # the fit was made at the relaxed slips
    fusion.method: "pacejka"          # a fusion trained for the base tyre does not fit this one
"""


@dataclass
class FitRow:
    """One model of the stage's table: live (the node), offline replay (all rows), `tyre fit` (|Vx| >= 5)."""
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
        return max(diffs) if diffs else math.nan


def run_fit(children: Any, s: Settings, env: Mapping[str, str], train_bags: Sequence[Path],
            held_out_bags: Sequence[Path]) -> tuple[Path, dict[str, Any]]:
    """`tyre fit` as a child process; (the fitted .tir, its JSON summary)."""
    fitted = s.out / "fit" / "fitted.tir"
    argv = [sys.executable, "-m", "tyre_node", "fit", *map(str, train_bags), "--val", *map(str, held_out_bags),
            "--profile", str(s.profile), "--params", FIT_PRESET, "-o", str(fitted),
            "--max-samples", str(QUICK_FIT_MAX_SAMPLES if s.quick else FIT_MAX_SAMPLES)]
    if s.quick:
        argv += ["--passes", "1"]
    run_tool(children, "fitter", argv, env, 120.0 if s.quick else 240.0, fitted)
    summary = json.loads(fitted.with_suffix(".json").read_text(encoding="utf-8"))
    profile = fitted.parent / "refit_profile.yaml"
    profile.write_text(REFIT_PROFILE.format(name=profile.name, tir=fitted.name), encoding="utf-8")
    return fitted, summary


def offline_mf_rmse(bags: Sequence[Path], profile: Path, tir: Path | None = None) -> dict[str, float]:
    """RMSE per channel (all rows, all wheels) of the Magic Formula the node serves with `profile`
    (and `tir` in place of its pacejka.tir_file) on `bags`: the trainer's replay."""
    import numpy as np

    from tyre_node.core.profiles import node_physics
    from tyre_node.fusion.dataset import fxfymz, load_bags

    model, rules, _tyre, _ = node_physics(profile, tir)
    samples, _, _ = load_bags(bags, model, rules)
    err = fxfymz(samples.pacejka) - fxfymz(samples.reference)
    return {c: float(np.sqrt(np.mean(err[:, i] ** 2))) for i, c in enumerate(CHANNELS)}


def fit_rows(stage6: Sequence[Any], stage6_live: Any, refit_live: Any, base_transient: Mapping[str, float],
             refit_offline: Mapping[str, float], summary: Mapping[str, Any]) -> list[FitRow]:
    """The table: base MF as served in stage 6, base MF at the relaxed slips, refit MF, fused (stage 6)."""
    by = {r.model: r for r in stage6}
    held = summary.get("held_out") or {}

    def fit_col(name: str) -> dict[str, float] | None:
        return {c: held[name][c]["rmse"] for c in CHANNELS} if name in held else None

    live6 = {m: {c: stage6_live.combined_rmse(m, c) for c in CHANNELS} for m in (PACEJKA, FUSED)}
    return [
        FitRow("base MF (stage 6)", live6[PACEJKA], by[PACEJKA].offline),
        FitRow("base MF, relaxed slips", None, base_transient, fit_col("base MF")),
        FitRow("refit MF, relaxed slips", {c: refit_live.combined_rmse(PACEJKA, c) for c in CHANNELS},
               refit_offline, fit_col("refit MF")),
        FitRow("fused (learned, stage 6)", live6[FUSED], by[FUSED].offline),
    ]


def _num(value: float | None, digits: int) -> str:
    return f"{value:.{digits}f}" if value is not None and math.isfinite(value) else "-"


def _cells(values: Mapping[str, float] | None, digits: int = 1) -> list[str]:
    return [_num(None if values is None else values[c], 2 if c == "Mz" else digits) for c in CHANNELS]


def rows_text(rows: Sequence[FitRow]) -> str:
    """Fixed-width table for the terminal."""
    head = (f"{'model':<25}| {'live (node)':^26} | {'offline replay, all rows':^26} | "
            f"{'tyre fit --val, |Vx|>=5':^26} | live/offline\n"
            f"{'':<25}|" + " |".join([f" {'Fx N':>8}{'Fy N':>9}{'Mz Nm':>9}"] * 3) + " |")
    lines = [head, "-" * len(head.splitlines()[0])]
    for r in rows:
        cols = [" ".join(f"{c:>8}" for c in _cells(v)) for v in (r.live, r.offline, r.fit_table)]
        diff = r.rel_diff()
        lines.append(f"{r.label:<25}| " + " | ".join(cols) + f" | {100 * diff:.3f} %" * math.isfinite(diff))
    return "\n".join(lines)


def rows_markdown(rows: Sequence[FitRow]) -> str:
    lines = ["| model | live Fx [N] | live Fy [N] | live Mz [N m] | offline Fx | offline Fy | offline Mz | "
             "tyre fit Fx | tyre fit Fy | tyre fit Mz | live/offline |",
             "|---|" + "---:|" * 10]
    for r in rows:
        diff = r.rel_diff()
        lines.append(f"| {r.label} | " + " | ".join(_cells(r.live) + _cells(r.offline) + _cells(r.fit_table))
                     + f" | {f'{100 * diff:.3f} %' if math.isfinite(diff) else '-'} |")
    return "\n".join(lines)


def parameters_markdown(summary: Mapping[str, Any]) -> str:
    lines = ["| name | base | fitted | 95 % CI | status |", "|---|---:|---:|---|---|"]
    for p in summary.get("parameters", []):
        ci = f"{p['ci95'][0]:.4g} .. {p['ci95'][1]:.4g}"
        lines.append(f"| {p['name']} | {p['base']:.6g} | {p['value']:.6g} | {ci} | {p['status']} |")
    return "\n".join(lines)


def stage_fit(children: Any, monitor: Any, s: Settings, env: Mapping[str, str], train_bags: Sequence[Path],
              stage6: Any, report: Any) -> list[FitRow]:
    """The stage (see the module docstring); returns its table's rows."""
    fitted, summary = run_fit(children, s, env, train_bags, stage6.bags)
    values = {p["name"]: p["value"] for p in summary["parameters"] if p["status"] == "fitted"}
    print("    fitted: " + (", ".join(f"{k} {v:.4f}" for k, v in values.items()) or "nothing"), flush=True)
    record_dir = s.out / "bags" / "fit"
    node = start_node(children, monitor, s, "node-fit", record_dir, env,
                      ["diagnostics.rmse_window:=1000000", f"model_dirs:={fitted.parent}"])
    changes: list[tuple[str, Any]] = [("fusion.method", "pacejka"), ("pacejka.transient", True),
                                      ("pacejka.tir_file", str(fitted))]
    switch_parameters(monitor, changes)
    sha = sha256_of(fitted)
    print("    switched at run time: " + ", ".join(f"{k} = {v}" for k, v in changes)
          + f" (sha256 {sha[:12]}...; every SetParameters result successful)", flush=True)
    confirmed: dict[str, str] = {}

    def confirm(latest: Any) -> None:
        if confirmed or latest is None or not latest.node:
            return
        if latest.node.get("tir_sha256") != sha[:12] or latest.node.get("pacejka_transient") != "True":
            raise DemoError(f"/diagnostics show tir {latest.node.get('tir')} ({latest.node.get('tir_sha256')}), "
                            f"pacejka_transient {latest.node.get('pacejka_transient')}: not the fitted file")
        confirmed.update(tir=latest.node.get("tir", ""), tir_sha256=sha[:12])
        print(f"    /diagnostics confirm: tir = {confirmed['tir']}, tir_sha256 = {sha[:12]}, pacejka_transient",
              flush=True)

    result, final, bags = drive_held_out(children, monitor, s, "fit", node, record_dir, confirm, confirmed,
                                         "refit drive", ("tir_sha256", sha))
    print("    offline replay of the refit recording (base and refit MF at the relaxed slips) ...", flush=True)
    profile = fitted.parent / "refit_profile.yaml"
    refit_offline = offline_mf_rmse(bags[-1:], profile)
    base_transient = offline_mf_rmse(bags[-1:], profile, tir=Path(summary["base"]))
    rows = fit_rows(stage6.rows, stage6.final, final, base_transient, refit_offline, summary)
    legs = ", ".join(r["label"] for r in result["schedule"])
    print(f"\n    held-out {legs}, RMSE over all 4 wheels:\n", flush=True)
    print_indented(rows_text(rows))
    diff = rows[2].rel_diff()
    agree, verdict = live_offline_agreement(diff, "refit MF live vs offline")
    (s.out / "fit_metrics.json").write_text(json.dumps(
        {"fitted": str(fitted), "values": values, "bags": [str(b) for b in bags],
         "rows": [{"model": r.label, "live": r.live, "offline": r.offline, "tyre_fit": r.fit_table} for r in rows],
         "max_live_offline_rel_diff": diff}, indent=1), encoding="utf-8")
    report.add("Stage 7: refitting the Magic Formula and switching the node to it", "\n".join([
        f"`tyre fit` (preset `{FIT_PRESET}`, at most {QUICK_FIT_MAX_SAMPLES if s.quick else FIT_MAX_SAMPLES} rows "
        f"per stage) on the training bags, with the stage-6 bag as `--val`: [`fit/fitted.tir`](fit/fitted.tir) "
        f"(sha256 `{sha[:12]}...`), its report [fit/fitted_report.md](fit/fitted_report.md), and "
        "[`fit/refit_profile.yaml`](fit/refit_profile.yaml), a profile naming it "
        "(`tyre train BAGS --profile fit/refit_profile.yaml` trains a fusion on top of the refit).", "",
        parameters_markdown(summary), "",
        f"A fresh node `{NODE_FQN}` was switched at run time by SetParameters: "
        + ", ".join(f"`{k}` = `{v}`" for k, v in changes) + "; /diagnostics and the recording "
        f"`{bags[-1].relative_to(s.out)}` name the fitted file. Then the held-out legs ({legs}) again.", "",
        "RMSE over all four wheels. *Live*: the node's last /diagnostics (the whole run). *Offline replay*: "
        "the recording replayed through the node's physics (`load_bags`), all rows. *tyre fit*: its held-out "
        "table on the stage-6 bag, rows at |Vx| >= 5 m/s (the fit's `--min-speed`). The base MF of stage 6 "
        "runs on the kinematic slips (`pacejka.transient: false`, the default profile); the fit is made, and "
        "the refit served, at the relaxed slips, so the row *base MF, relaxed slips* is the like-for-like "
        "baseline. The fused row is stage 4's learned fusion on the base MF (a fusion trained on the refit "
        "needs another training run: `tyre train --profile fit/refit_profile.yaml`).", "",
        rows_markdown(rows), "",
        f"Refit MF live vs offline: largest relative difference {verdict}.", "",
        *[f"![{p.stem}](fit/{p.name})" for p in sorted(fitted.parent.glob(f"{fitted.stem}_*.png"))]]))
    if not agree:
        raise DemoError(f"the refit MF's live and offline RMSE differ by {100 * diff:.2f} % "
                        f"(> {100 * LIVE_OFFLINE_TOLERANCE:g} %): the node and the replay disagree")
    return rows
