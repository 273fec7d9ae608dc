"""Physics demo: Magic Formula vs brush twin for the default tyre, as a table and PNG plots.

For PacejkaBook_Defaults.tir (205/60R15, FNOMIN 4000 N) at 0.5, 1 and 1.5 x FNOMIN: Fx(kappa),
Fy(alpha) and Mz(alpha), Magic Formula (solid) against its brush twin (dashed), and a step-steer
transient at LONGVL (steady MF, transient brush, MF on relaxed slips). Angles in degrees on the
plots and in the table; everything else SI.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

LOAD_FACTORS = (0.5, 1.0, 1.5)
COLOURS = ("tab:blue", "tab:orange", "tab:green")


def _sweep(mf: Any, tp: Any, fz: float, kappa: np.ndarray, alpha: np.ndarray) -> tuple[Any, Any]:
    """MF result and brush twin result along a slip sweep at one load."""
    from tyre_node.physics.brush import brush_forces, brush_params_from_mf
    fz_arr = np.full(np.broadcast_shapes(kappa.shape, alpha.shape), fz)
    r = mf.evaluate(fz_arr, kappa + 0 * fz_arr, alpha + 0 * fz_arr, 0.0, 0.0, tp["LONGVL"], tp["INFLPRES"])
    return r, brush_forces(brush_params_from_mf(r), fz_arr, kappa, alpha)


def _table(mf: Any, tp: Any, loads: list[float]) -> str:
    from tyre_node.demo.report import table
    kappa, alpha, zero = np.linspace(-0.6, 0.6, 2401), np.radians(np.linspace(-20.0, 20.0, 2401)), np.zeros(1)
    rows = []
    for fz in loads:
        r0 = mf.evaluate(np.array([fz]), zero, zero, 0.0, 0.0, tp["LONGVL"], tp["INFLPRES"])
        (rx, bx), (ry, by) = _sweep(mf, tp, fz, kappa, zero), _sweep(mf, tp, fz, zero, alpha)
        rt, bt = _sweep(mf, tp, fz, zero, np.radians([-0.01, 0.01]))
        trail = [-np.diff(x.Mz)[0] / np.diff(x.Fy)[0] for x in (rt, bt)]     # -dMz/dFy: offsets cancel
        rows.append([f"{fz:.0f}", f"{float(r0.Kxk[0]):.0f}", f"{float(r0.Kya[0]):.0f}", f"{1e3 * float(r0.a2[0]):.1f}",
                     f"{float(r0.mux[0]):.3f}", f"{float(r0.muy[0]):.3f}", f"{1e3 * abs(float(r0.sigmax[0])):.1f}",
                     f"{1e3 * abs(float(r0.sigmay[0])):.1f}",
                     *(f"{np.max(np.abs(m)):.{d}f}/{np.max(np.abs(b)):.{d}f}"
                       for m, b, d in ((rx.Fx, bx.Fx, 0), (ry.Fy, by.Fy, 0), (ry.Mz, by.Mz, 1))),
                     f"{1e3 * trail[0]:.1f}/{1e3 * trail[1]:.1f}"])
    return table(["Fz [N]", "Kxk [N]", "Kya [N/rad]", "2a [mm]", "mux", "muy", "sig_k [mm]", "sig_a [mm]",
                  "Fx pk MF/brush [N]", "Fy pk MF/brush [N]", "Mz pk MF/brush [Nm]", "t0 MF/brush [mm]"],
                 rows, markdown=False)


def _slip_plots(mf: Any, tp: Any, loads: list[float], out: Path) -> None:
    """Fx(kappa), Fy(alpha), Mz(alpha): Magic Formula solid, brush twin dashed, one colour per load."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    kappa, alpha_deg, zero = np.linspace(-0.5, 0.5, 801), np.linspace(-20.0, 20.0, 801), np.zeros(1)
    for name, title, xlabel, x, ylabel, channel in (
            ("fx_kappa", "Longitudinal force", "slip ratio κ [-]", kappa, "Fx [N]", "Fx"),
            ("fy_alpha", "Lateral force", "slip angle α [deg]", alpha_deg, "Fy [N]", "Fy"),
            ("mz_alpha", "Self-aligning moment", "slip angle α [deg]", alpha_deg, "Mz [N m]", "Mz")):
        fig, ax = plt.subplots(figsize=(8.0, 5.2), dpi=120)
        for fz, colour in zip(loads, COLOURS, strict=True):
            r, b = (_sweep(mf, tp, fz, kappa, zero) if channel == "Fx" else
                    _sweep(mf, tp, fz, zero, np.radians(alpha_deg)))
            ax.plot(x, getattr(r, channel), color=colour, lw=2.0, label=f"Fz = {fz:.0f} N")
            ax.plot(x, getattr(b, channel), color=colour, lw=1.6, ls="--")
        ax.set(title=f"{title}, pure slip — {tp.name}", xlabel=xlabel, ylabel=ylabel)
        ax.grid(True, alpha=0.35)
        ax.axhline(0.0, color="0.6", lw=0.8)
        ax.axvline(0.0, color="0.6", lw=0.8)
        handles, labels = ax.get_legend_handles_labels()
        ax.legend([*handles, Line2D([], [], color="k", lw=2.0), Line2D([], [], color="k", lw=1.6, ls="--")],
                  [*labels, "Magic Formula", "brush twin"], fontsize=9, loc="best")
        fig.tight_layout()
        fig.savefig(out / f"{name}.png")
        plt.close(fig)


def step_steer(mf: Any, tp: Any, steer_deg: float = 3.0, rate_hz: float = 1000.0,
               duration_s: float = 0.4, t_step_s: float = 0.05) -> dict[str, np.ndarray]:
    """Step in slip angle at LONGVL and FNOMIN, replayed through the shared wheel evaluator."""
    from tyre_node.physics.wheel import WheelModel, replay
    n = int(round(duration_s * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    stamps = np.round(t * 1e9).astype(np.int64)
    alpha = np.where(t >= t_step_s, math.radians(steer_deg), 0.0)
    inputs = {"Fz": np.full(n, tp["FNOMIN"]), "kappa": np.zeros(n), "alpha": alpha}
    plain = replay(WheelModel(mf), inputs, stamps)
    transient = replay(WheelModel(mf, pacejka_transient=True), inputs, stamps)
    return {"t": t, "alpha": alpha, "alpha_relaxed": plain.alpha_relaxed,
            "Fy_mf": plain.pacejka[:, 1], "Fy_brush": plain.brush[:, 1], "Fy_mf_transient": transient.pacejka[:, 1]}


def _step_plot(mf: Any, tp: Any, out: Path) -> str:
    """step_steer.png; the one-line summary of the step."""
    import matplotlib.pyplot as plt
    s = step_steer(mf, tp)
    r = mf.evaluate(np.array([tp["FNOMIN"]]), np.zeros(1), np.zeros(1), 0.0, 0.0, tp["LONGVL"], tp["INFLPRES"])
    sigma_alpha = abs(float(r.sigmay[0]))
    tau = sigma_alpha / tp["LONGVL"]
    fig, (ax, ax_a) = plt.subplots(2, 1, figsize=(8.0, 6.4), dpi=120, sharex=True,
                                   gridspec_kw={"height_ratios": [2.2, 1.0]})
    ms = 1e3 * s["t"]
    ax.plot(ms, s["Fy_mf"], color="tab:blue", lw=2.0, label="Magic Formula, steady state")
    ax.plot(ms, s["Fy_mf_transient"], color="tab:purple", lw=1.6, label="Magic Formula on relaxed slip")
    ax.plot(ms, s["Fy_brush"], color="tab:red", lw=1.6, ls="--", label="brush twin on relaxed slip (transient brush)")
    ax.set(ylabel="Fy [N]",
           title=f"Step steer 0 → 3° at Vx = {tp['LONGVL']:.1f} m/s, Fz = {tp['FNOMIN']:.0f} N — {tp.name}")
    ax.grid(True, alpha=0.35)
    ax.axvline(50.0 + 1e3 * tau, color="0.5", lw=0.9, ls=":")
    ax.annotate(f"τ = σα/Vx = {1e3 * tau:.1f} ms (σα = {1e3 * sigma_alpha:.0f} mm)",
                xy=(50.0 + 1e3 * tau, 0.5 * s["Fy_mf"][-1]),
                xytext=(8, 0), textcoords="offset points", fontsize=9, va="center")
    ax.legend(fontsize=9, loc="upper right" if s["Fy_mf"][-1] < 0 else "lower right")  # the empty side
    ax_a.plot(ms, np.degrees(s["alpha"]), color="k", lw=1.6, label="input α")
    ax_a.plot(ms, np.degrees(s["alpha_relaxed"]), color="tab:red", lw=1.6, ls="--", label="relaxed α'")
    ax_a.set(xlabel="time [ms]", ylabel="slip angle [deg]")
    ax_a.grid(True, alpha=0.35)
    ax_a.legend(fontsize=9, loc="lower right")
    fig.tight_layout()
    fig.savefig(out / "step_steer.png")
    plt.close(fig)
    after = s["t"] >= 0.05
    reached = np.tan(s["alpha_relaxed"]) >= (1 - math.exp(-1)) * math.tan(s["alpha"][-1])
    t63 = float(s["t"][np.argmax(after & reached)]) - 0.05
    return (f"step steer: sigma_alpha = {1e3 * sigma_alpha:.1f} mm, tau = sigma_alpha / Vx = {1e3 * tau:.1f} ms; "
               f"relaxed tan(alpha') reaches 63 % of the step {1e3 * t63:.0f} ms after it (1 kHz samples); "
               f"final Fy: MF {s['Fy_mf'][-1]:.0f} N, transient brush {s['Fy_brush'][-1]:.0f} N")


def run_physics_demo(out: Path) -> Path:
    """Print the MF-vs-brush table and write fx_kappa, fy_alpha, mz_alpha, step_steer PNGs to `out`."""
    from tyre_node.physics.mf import MagicFormula
    from tyre_node.physics.tir import read_tir
    from tyre_node.resources import default_tir_path
    out.mkdir(parents=True, exist_ok=True)
    tp, use_mode = read_tir(default_tir_path()), 111
    mf = MagicFormula(tp, use_mode=use_mode)
    loads = [factor * tp["FNOMIN"] for factor in LOAD_FACTORS]
    print(f"{tp.name}: Magic Formula (FITTYP {tp.fittyp}, useMode {use_mode}) vs its brush twin, "
          f"Vx = {tp['LONGVL']} m/s, p = {tp['INFLPRES'] / 1e3:.0f} kPa; "
          "peaks over |kappa| <= 0.6 and |alpha| <= 20 deg, t0 = trail at alpha -> 0")
    print(_table(mf, tp, loads))
    _slip_plots(mf, tp, loads, out)
    print(_step_plot(mf, tp, out))
    return out
