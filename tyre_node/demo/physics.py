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


def _setup(tir: Path | None, use_mode: int) -> tuple[Any, Any]:
    from tyre_node.physics.mf import MagicFormula
    from tyre_node.physics.tir import read_tir
    from tyre_node.resources import default_tir_path, resolve_resource
    tp = read_tir(default_tir_path() if tir is None else resolve_resource(tir))
    return tp, MagicFormula(tp, use_mode=use_mode)


def _sweep(mf: Any, tp: Any, fz: float, kappa: np.ndarray, alpha: np.ndarray) -> tuple[Any, Any]:
    """MF result and brush twin result along a slip sweep at one load."""
    from tyre_node.physics.brush import brush_forces, brush_params_from_mf
    fz_arr = np.full(np.broadcast_shapes(kappa.shape, alpha.shape), fz)
    r = mf.evaluate(fz_arr, kappa + 0 * fz_arr, alpha + 0 * fz_arr, 0.0, 0.0, tp["LONGVL"], tp["INFLPRES"])
    return r, brush_forces(brush_params_from_mf(r), fz_arr, kappa, alpha)


def _table(mf: Any, tp: Any, loads: list[float]) -> str:
    kappa = np.linspace(-0.6, 0.6, 2401)
    alpha = np.radians(np.linspace(-20.0, 20.0, 2401))
    rows = [f"{'Fz [N]':>8} {'Kxk [N]':>9} {'Kya [N/rad]':>12} {'2a [mm]':>8} {'mux':>6} {'muy':>6} "
            f"{'sig_k [mm]':>10} {'sig_a [mm]':>10} {'Fx pk MF/brush [N]':>19} {'Fy pk MF/brush [N]':>19} "
            f"{'Mz pk MF/brush [Nm]':>20} {'t0 MF/brush [mm]':>17}"]
    for fz in loads:
        r0 = mf.evaluate(np.array([fz]), np.zeros(1), np.zeros(1), 0.0, 0.0, tp["LONGVL"], tp["INFLPRES"])
        rx, bx = _sweep(mf, tp, fz, kappa, np.zeros(1))
        ry, by = _sweep(mf, tp, fz, np.zeros(1), alpha)
        small = np.radians([-0.01, 0.01])
        rt, bt = _sweep(mf, tp, fz, np.zeros(1), small)
        trail_mf = -np.diff(rt.Mz)[0] / np.diff(rt.Fy)[0]      # -dMz/dFy: offsets cancel
        trail_brush = -np.diff(bt.Mz)[0] / np.diff(bt.Fy)[0]
        rows.append(
            f"{fz:8.0f} {float(r0.Kxk[0]):9.0f} {float(r0.Kya[0]):12.0f} {1e3 * float(r0.a2[0]):8.1f} "
            f"{float(r0.mux[0]):6.3f} {float(r0.muy[0]):6.3f} {1e3 * abs(float(r0.sigmax[0])):10.1f} "
            f"{1e3 * abs(float(r0.sigmay[0])):10.1f} "
            f"{np.max(np.abs(rx.Fx)):9.0f}/{np.max(np.abs(bx.Fx)):<9.0f} "
            f"{np.max(np.abs(ry.Fy)):9.0f}/{np.max(np.abs(by.Fy)):<9.0f} "
            f"{np.max(np.abs(ry.Mz)):9.1f}/{np.max(np.abs(by.Mz)):<10.1f} "
            f"{1e3 * trail_mf:8.1f}/{1e3 * trail_brush:<8.1f}")
    return "\n".join(rows)


def _figure(title: str, xlabel: str, ylabel: str) -> tuple[Any, Any]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8.0, 5.2), dpi=120)
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.35)
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.axvline(0.0, color="0.6", lw=0.8)
    return fig, ax


def _finish(fig: Any, ax: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    handles, labels = ax.get_legend_handles_labels()
    handles += [Line2D([], [], color="k", lw=2.0), Line2D([], [], color="k", lw=1.6, ls="--")]
    labels += ["Magic Formula", "brush twin"]
    ax.legend(handles, labels, fontsize=9, loc="best")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _slip_plots(mf: Any, tp: Any, loads: list[float], out: Path) -> list[Path]:
    kappa = np.linspace(-0.5, 0.5, 801)
    alpha_deg = np.linspace(-20.0, 20.0, 801)
    alpha = np.radians(alpha_deg)
    name = tp.name
    fx_fig, fx_ax = _figure(f"Longitudinal force, pure slip — {name}", "slip ratio κ [-]", "Fx [N]")
    fy_fig, fy_ax = _figure(f"Lateral force, pure slip — {name}", "slip angle α [deg]", "Fy [N]")
    mz_fig, mz_ax = _figure(f"Self-aligning moment, pure slip — {name}", "slip angle α [deg]", "Mz [N m]")
    for fz, colour in zip(loads, COLOURS, strict=True):
        label = f"Fz = {fz:.0f} N"
        rx, bx = _sweep(mf, tp, fz, kappa, np.zeros(1))
        fx_ax.plot(kappa, rx.Fx, color=colour, lw=2.0, label=label)
        fx_ax.plot(kappa, bx.Fx, color=colour, lw=1.6, ls="--")
        ry, by = _sweep(mf, tp, fz, np.zeros(1), alpha)
        fy_ax.plot(alpha_deg, ry.Fy, color=colour, lw=2.0, label=label)
        fy_ax.plot(alpha_deg, by.Fy, color=colour, lw=1.6, ls="--")
        mz_ax.plot(alpha_deg, ry.Mz, color=colour, lw=2.0, label=label)
        mz_ax.plot(alpha_deg, by.Mz, color=colour, lw=1.6, ls="--")
    return [_finish(fx_fig, fx_ax, out / "fx_kappa.png"), _finish(fy_fig, fy_ax, out / "fy_alpha.png"),
            _finish(mz_fig, mz_ax, out / "mz_alpha.png")]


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


def _step_plot(mf: Any, tp: Any, out: Path) -> tuple[Path, str]:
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
    ax.set_ylabel("Fy [N]")
    ax.set_title(f"Step steer 0 → 3° at Vx = {tp['LONGVL']:.1f} m/s, Fz = {tp['FNOMIN']:.0f} N — {tp.name}")
    ax.grid(True, alpha=0.35)
    ax.axvline(50.0 + 1e3 * tau, color="0.5", lw=0.9, ls=":")
    ax.annotate(f"τ = σα/Vx = {1e3 * tau:.1f} ms (σα = {1e3 * sigma_alpha:.0f} mm)",
                xy=(50.0 + 1e3 * tau, 0.5 * s["Fy_mf"][-1]),
                xytext=(8, 0), textcoords="offset points", fontsize=9, va="center")
    ax.legend(fontsize=9, loc="upper right" if s["Fy_mf"][-1] < 0 else "lower right")  # the empty side
    ax_a.plot(ms, np.degrees(s["alpha"]), color="k", lw=1.6, label="input α")
    ax_a.plot(ms, np.degrees(s["alpha_relaxed"]), color="tab:red", lw=1.6, ls="--", label="relaxed α'")
    ax_a.set_xlabel("time [ms]")
    ax_a.set_ylabel("slip angle [deg]")
    ax_a.grid(True, alpha=0.35)
    ax_a.legend(fontsize=9, loc="lower right")
    fig.tight_layout()
    path = out / "step_steer.png"
    fig.savefig(path)
    plt.close(fig)
    after = s["t"] >= 0.05
    reached = np.tan(s["alpha_relaxed"]) >= (1 - math.exp(-1)) * math.tan(s["alpha"][-1])
    t63 = float(s["t"][np.argmax(after & reached)]) - 0.05
    summary = (f"step steer: sigma_alpha = {1e3 * sigma_alpha:.1f} mm, tau = sigma_alpha / Vx = {1e3 * tau:.1f} ms; "
               f"relaxed tan(alpha') reaches 63 % of the step {1e3 * t63:.0f} ms after it (1 kHz samples); "
               f"final Fy: MF {s['Fy_mf'][-1]:.0f} N, transient brush {s['Fy_brush'][-1]:.0f} N")
    return path, summary


def run_physics_demo(out_dir: Path, tir: Path | None = None, use_mode: int = 111) -> Path:
    """Print the MF-vs-brush table and write fx_kappa, fy_alpha, mz_alpha, step_steer PNGs to out_dir."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tp, mf = _setup(tir, use_mode)
    loads = [factor * tp["FNOMIN"] for factor in LOAD_FACTORS]
    print(f"{tp.name}: Magic Formula (FITTYP {tp.fittyp}, useMode {use_mode}) vs its brush twin, "
          f"Vx = {tp['LONGVL']} m/s, p = {tp['INFLPRES'] / 1e3:.0f} kPa; "
          "peaks over |kappa| <= 0.6 and |alpha| <= 20 deg, t0 = trail at alpha -> 0")
    print(_table(mf, tp, loads))
    _slip_plots(mf, tp, loads, out)
    _, summary = _step_plot(mf, tp, out)
    print(summary)
    return out
