"""`tyre fit`: refit the Magic Formula from recorded bags and write the fitted .tir and its report."""
from __future__ import annotations

import argparse
import datetime as _dt
import functools
import json
import sys
import time
from pathlib import Path
from typing import Any

from tyre_node.cli import UserError
from tyre_node.contract import FORCE_UNITS

HELP = "refit the Magic Formula (scaling factors or coefficients) from recorded bags; writes a .tir"

EPILOG = """\
How it fits. Every wheel's states are replayed in stamp order through the node's physics (the
--profile's, with --tir as pacejka.tir_file), relaxation included, and paired with the references.
The Magic Formula is fitted at the relaxed slips (what the node serves with pacejka.transient:
true), in stages as tyre engineers do:
  1. pure Fx  (Fx residual; LMUX LKX LCX LEX ... or PCX1 PDX* PEX* PKX* ...)
  2. pure Fy  (Fy residual; LMUY LKY LCY LEY LKYC ... or PCY1 PDY* PEY* PKY* ...)
  3. combined (Fx and Fy; LXAL LYKA LVYKA or RBX* RCX1 REX* RBY* RVY* ...)
  4. Mz       (Mz residual; LTR LRES LS LKZC or QBZ* QCZ1 QDZ* QEZ* QHZ*)
  5. relaxation (replayed Fx, Fy; LONGITUDINAL/LATERAL_STIFFNESS or LSGKP/LSGAL)
each by scipy.optimize.least_squares (trust-region reflective, physical bounds, soft_l1 loss),
residuals in N and N m weighted by each channel's RMS, on a seeded subsample of at most
--max-samples rows (the RMSE figures use all rows). Only the names the base file's FITTYP uses
are fitted. Values the data do not excite or cannot pin down (95 % CI wider than a 10 % change)
stay at the base value (unless --fit-all) and are listed as such, with the manoeuvres that would
identify them; pairs that correlate above 0.95 are listed too.

Writes FITTED.tir (the base file with the fitted values replaced in place, a header comment with
version, date, bag hashes, parameters and RMSE before/after), FITTED.json and FITTED_report.md +
PNGs. Point the node at it with -p pacejka.tir_file:=FITTED.tir (and pacejka.transient:=true for
the slips it was fitted at).

exit status: 0 fitted; 2 bad input (message on stderr); 3 the fit did not converge (no .tir
unless --force, whose header then says so).

examples:
  tyre fit bags/train/* --val bags/eval/* --tir config/tyres/PacejkaBook_Defaults.tir -o out/fitted.tir
  tyre fit bags/run1 --params pure -o out/pure.tir --bootstrap 50
  tyre fit bags/run1 --params LMUX,LMUY,LKY -o out/three.tir --fit-all --force
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bags", nargs="+", type=Path, metavar="BAG", help="training bags (folders or .mcap files)")
    parser.add_argument("--val", nargs="+", type=Path, default=[], metavar="BAG",
                        help="held-out bags: the report's table of base MF, refit MF (and fused) on them")
    parser.add_argument("--tir", type=Path, default=None, metavar="BASE.tir",
                        help="the base .tir to refit (default: the profile's pacejka.tir_file)")
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="FITTED.tir", help="the .tir to write")
    parser.add_argument("--params", default="scaling", metavar="PRESET|A,B,...",
                        help="scaling (default), shifts, pure, combined, relaxation, presets joined by '+', or a "
                             "comma-separated list of names (e.g. LMUX,LKY,PDY1)")
    parser.add_argument("--fittyp", type=int, default=None, metavar="N",
                        help="refuse a base file of another FITTYP (e.g. 61 for a preset made for MF 6.1)")
    parser.add_argument("--profile", type=Path, default=None, metavar="FILE",
                        help="node params file whose physics to replay through (default: config/tyre_node.yaml)")
    parser.add_argument("--checkpoint", type=Path, default=None, metavar="CK.safetensors",
                        help="a fusion checkpoint: the held-out table adds refit MF + this fusion")
    parser.add_argument("--seed", type=int, default=0, metavar="N",
                        help="seed of the subsample and bootstrap (default 0)")
    parser.add_argument("--max-samples", type=int, default=100_000, metavar="N",
                        help="residual rows per stage (a seeded subsample beyond; default 100000)")
    parser.add_argument("--passes", type=int, default=2, metavar="N",
                        help="times the stage sequence runs, replaying with the fitted tyre between (default 2)")
    parser.add_argument("--min-speed", type=float, default=5.0, metavar="M/S",
                        help="rows slower than this are not fitted (low-speed slip damping; default 5)")
    parser.add_argument("--transient-limit", type=float, default=0.005, metavar="X",
                        help="rows whose relaxed slip is further than this from the kinematic one are not "
                             "fitted by the steady stages (default 0.005)")
    parser.add_argument("--loss", default="soft_l1", choices=("linear", "soft_l1", "huber", "cauchy"),
                        help="least-squares loss (default soft_l1)")
    parser.add_argument("--max-nfev", type=int, default=200, metavar="N",
                        help="function evaluations per least-squares run before it counts as not converged "
                             "(default 200)")
    parser.add_argument("--bootstrap", type=int, default=0, metavar="N",
                        help="also a block bootstrap over 1 s blocks with N resamples (CIs then from it)")
    parser.add_argument("--jobs", type=int, default=2, metavar="N", help="processes replaying bags (default 2)")
    parser.add_argument("--force", action="store_true",
                        help="overwrite the output; write it even if the fit did not converge")
    parser.add_argument("--fit-all", action="store_true",
                        help="fit the values the data do not excite or pin down too (by default they stay at "
                             "base); the report marks them 'forced'")
    parser.add_argument("--no-report", action="store_true", help="skip the report (markdown and PNGs)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def _physics(profile: Path | None, tir: Path | None) -> tuple[Any, Any]:
    """(model, rules) for a worker process (module-level: it must pickle)."""
    from tyre_node.cli.train import node_physics

    model, rules, _, _ = node_physics(profile, tir)
    return model, rules


def _load(paths: list[Path], what: str, args: argparse.Namespace, model: Any, rules: Any) -> tuple[Any, Any, list]:
    from tyre_node.bag.reader import BagError
    from tyre_node.cli.train import check_bags
    from tyre_node.fusion.dataset import load_bags

    check_bags(paths, what)
    try:
        return load_bags(paths, model, rules, progress=not args.quiet, jobs=args.jobs,
                         physics=functools.partial(_physics, args.profile, args.tir))
    except (BagError, ValueError, OSError) as err:
        raise UserError(f"{what} bags: {err}") from None


def _selection(text: str) -> str | list[str]:
    return [t.strip() for t in text.split(",") if t.strip()] if "," in text or text.upper() == text else text


def run(args: argparse.Namespace) -> int:
    from tyre_node import __version__
    from tyre_node.cli.train import node_physics
    from tyre_node.fit import params as fit_params
    from tyre_node.fit.data import FitDataError, fit_data, node_forces
    from tyre_node.fit.solve import FitConfig, fit, summary_rows
    from tyre_node.fit.tirwrite import TirWriteError, write_fitted
    from tyre_node.fusion.metrics import as_json

    if args.output.suffix.lower() != ".tir":
        raise UserError(f"the output must end in .tir, got {args.output}")
    if args.output.exists() and not args.force:
        raise UserError(f"{args.output} exists; give --force to overwrite it")
    if args.max_samples < 100 or args.passes < 1 or args.bootstrap < 0 or args.jobs < 1 or args.max_nfev < 1:
        raise UserError("--max-samples must be >= 100, --passes, --jobs and --max-nfev >= 1, --bootstrap >= 0")
    model, rules, tyre, profile = node_physics(args.profile, args.tir)
    if args.fittyp is not None and tyre.fittyp != args.fittyp:
        raise UserError(f"{tyre.name} is FITTYP {tyre.fittyp} (MF {tyre.mf_version}), not the {args.fittyp} asked for")
    selection = _selection(args.params)
    try:
        chosen, unused = fit_params.resolve(selection, model.mf)
    except ValueError as err:
        raise UserError(str(err)) from None
    if unused and not isinstance(selection, str):
        raise UserError(f"{', '.join(unused)} change nothing in {tyre.name} (FITTYP {tyre.fittyp}, "
                        f"MF {tyre.mf_version}: not in its equations, or scaling a coefficient that is zero)")
    if not chosen:
        raise UserError(f"nothing to fit: {args.params} has no name that MF {tyre.mf_version} uses")

    clock = _Clock()
    train, stats, hashes = _load(list(args.bags), "training", args, model, rules)
    clock.lap("replay")
    try:
        data = fit_data(train, "training", args.min_speed, args.transient_limit)
    except FitDataError as err:
        raise UserError(str(err)) from None
    config = FitConfig(max_samples=args.max_samples, loss=args.loss, seed=args.seed, passes=args.passes,
                       fit_all=args.fit_all, bootstrap=args.bootstrap, progress=not args.quiet,
                       max_nfev=args.max_nfev)
    outcome = fit(data, model.mf, model, chosen, config)
    clock.lap("fit")

    fitted_tyre = tyre.with_overrides(**outcome.values) if outcome.values else tyre
    base_train = node_forces(model, tyre, train)
    rmse = _rmse(base_train, node_forces(model, fitted_tyre, train), train, data.steady)
    clock.lap("rmse")
    if not outcome.converged and not args.force:
        _print_table(outcome, rmse)
        failed = [f"{s.name}: {s.message}" for s in outcome.stages if not s.success]
        print(f"tyre fit: the fit did not converge ({'; '.join(failed)}); no .tir written "
              "(--force writes it, marked as not converged)", file=sys.stderr)
        return 3
    header = _header(__version__, args, tyre, hashes, outcome, rmse)
    try:
        written = write_fitted(args.output, Path(tyre.path), outcome.values, tyre, header, force=args.force)
    except TirWriteError as err:
        raise UserError(str(err)) from None
    # what the fit reports is what the written file gives through the node's evaluator: the same
    # numbers when it reads back the same values (the MF is its parameters and FITTYP), else replayed
    if dict(written.params) != dict(fitted_tyre.params) or written.fittyp != fitted_tyre.fittyp:
        rmse = _rmse(base_train, node_forces(model, written, train), train, data.steady)
    clock.lap("write and check")

    held_out = None
    if args.val:
        held_out = _held_out(args, model, rules, tyre, written)
        clock.lap("held out")
    summary = {"tool": f"tyre fit (tyre_node {__version__})", "date": _now(), "base": tyre.path,
               "base_sha256": tyre.sha256, "output": str(args.output), "fittyp": tyre.fittyp,
               "params": args.params, "without_effect": unused, "profile": profile,
               "converged": outcome.converged, "bags": hashes, "replay": stats.as_dict(),
               "rows": {"all": len(data), "fitted": int(data.steady.sum()), "min_speed": args.min_speed,
                        "transient_limit": args.transient_limit},
               "stages": [s.__dict__ for s in outcome.stages], "parameters": summary_rows(outcome),
               "rmse_train": rmse, "held_out": None if held_out is None else as_json(held_out[0]),
               "seconds": clock.laps, "pass_seconds": outcome.pass_seconds}
    args.output.with_suffix(".json").write_text(json.dumps(summary, indent=2, default=str) + "\n", encoding="utf-8")
    report = None
    if not args.no_report:
        from tyre_node.fit.report import write_report

        report = write_report(args.output, summary, outcome, train, model, tyre, written, held_out)
    _print_table(outcome, rmse)
    if held_out is not None:
        for name, per in held_out[0].items():
            print(f"held-out {name:<17} Fx {per['Fx'].rmse:8.1f} N  Fy {per['Fy'].rmse:8.1f} N  "
                  f"Mz {per['Mz'].rmse:7.2f} N m")
    print(f"wrote {args.output}, {args.output.with_suffix('.json').name}" + (f", {report}" if report else ""))
    return 0 if outcome.converged else 3


def _held_out(args: argparse.Namespace, model: Any, rules: Any, tyre: Any, written: Any) -> tuple[dict, Any, dict]:
    """Metrics on the --val bags of base MF, refit MF and (with --checkpoint) refit MF + fusion."""
    import numpy as np

    from tyre_node.fit.data import FitDataError, fit_data, node_outputs
    from tyre_node.fusion.features import fxfymz
    from tyre_node.fusion.metrics import compare_models

    samples, _, _ = _load(list(args.val), "held-out", args, model, rules)
    try:
        fit_data(samples, "held-out", 0.0, float("inf"))  # NaN and size checks only
    except FitDataError as err:
        raise UserError(str(err)) from None
    predictions = {"base MF": fxfymz(node_outputs(model, tyre, samples)[1])}
    relaxed, pacejka, brush = node_outputs(model, written, samples)
    predictions["refit MF"] = fxfymz(pacejka)
    if args.checkpoint is not None:
        from tyre_node.fusion.inference import CheckpointError, load_fusion

        try:
            fusion = load_fusion(args.checkpoint, model)
        except CheckpointError as err:
            raise UserError(f"--checkpoint: {err}") from None
        trained_on = fusion.info.get("tyre") if isinstance(fusion.info, dict) else None
        if isinstance(trained_on, dict) and trained_on.get("sha256") == tyre.sha256:
            print(f"tyre fit: warning: --checkpoint {args.checkpoint.name} was trained on the base tyre "
                  f"{tyre.name}: it corrects the base MF, so 'refit MF + fusion' is not the fusion a refit "
                  "would get (train one with `tyre train --profile` naming the fitted file)", file=sys.stderr)
        if fusion.fusion_model is not None:  # its fused path's slips: the written tyre's lengths at its scale
            from dataclasses import replace

            from tyre_node.fusion.dataset import relaxed_by
            from tyre_node.physics.mf import MagicFormula

            written_mf = MagicFormula(written, use_mode=model.use_mode)
            relaxed = relaxed_by(samples, replace(fusion.fusion_model, mf=written_mf))
        predictions["refit MF + fusion"] = fusion.fuse_batch(samples.op, pacejka, brush, relaxed)
    # scored where the MF applies: the fit's --min-speed (the low-speed slip damping is no MF's)
    rows = np.abs(samples.op["Vx"]) >= args.min_speed
    samples = samples.subset(np.flatnonzero(rows))
    predictions = {name: pred[rows] for name, pred in predictions.items()}
    return compare_models(predictions, fxfymz(samples.reference)), samples, predictions


def _rmse(base: Any, refit: Any, samples: Any, steady: Any) -> dict[str, dict[str, float]]:
    """Training RMSE per channel of base and refit, on the fitted rows and on all rows."""
    from tyre_node.fusion.features import fxfymz
    from tyre_node.fusion.metrics import model_metrics

    reference = fxfymz(samples.reference)
    return {name + suffix: {ch: m.rmse for ch, m in model_metrics(pred[rows], reference[rows]).items()}
            for name, pred in (("base", base), ("refit", refit))
            for rows, suffix in ((steady, ""), (slice(None), " (all rows)"))}


class _Clock:
    """Wall seconds of each phase (the JSON's "seconds": bench/bench_fit.py reads them)."""

    def __init__(self) -> None:
        self.laps: dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, phase: str) -> None:
        now = time.perf_counter()
        self.laps[phase], self._last = round(now - self._last, 3), now


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()


def _header(version: str, args: argparse.Namespace, tyre: Any, hashes: list, outcome: Any, rmse: dict) -> list[str]:
    fitted = ", ".join(f"{k}={v:.6g}" for k, v in outcome.values.items()) or "none"
    lines = [f"fitted by tyre fit (tyre_node {version}) on {_now()}",
             f"base file: {Path(tyre.path).name} (sha256 {tyre.sha256})",
             f"parameter set: {args.params}; fitted: {fitted}"]
    held = [p.name for p in outcome.parameters if not p.fitted]
    if held:
        lines.append(f"held at base (not identified by the data): {', '.join(held)}")
    for h in hashes:
        lines.append(f"bag {Path(h['path']).name}: sha256 {h['sha256']} ({h['paired']} paired states)")
    before, after = rmse["base"], rmse["refit"]
    lines.append("training RMSE (fitted rows) before -> after: " + ", ".join(
        f"{ch} {before[ch]:.4g} -> {after[ch]:.4g} {FORCE_UNITS[ch]}" for ch in before))
    if not outcome.converged:
        lines.append("WARNING: THE FIT DID NOT CONVERGE; written because --force was given")
    return lines


def _print_table(outcome: Any, rmse: dict) -> None:
    from tyre_node.tables import table

    print(table(["name", "stage", "base", "fitted", "95 % CI", "status"],
                [[p.name, p.stage, f"{p.base:.5g}", f"{p.value:.5g}" if p.fitted else "(base)",
                  f"[{p.ci[0]:.5g}, {p.ci[1]:.5g}]" if p.fitted else "", p.status] for p in outcome.parameters],
                markdown=False))
    changes = ", ".join(f"{ch} {rmse['base'][ch]:.1f} -> {rmse['refit'][ch]:.1f}" for ch in rmse["base"])
    print(f"training RMSE (fitted rows) base -> refit: {changes}")
