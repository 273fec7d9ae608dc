"""`tyre eval`: the fusion's generalisation suite (cross-validation over plants, manoeuvres and roads)."""
from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import replace
from pathlib import Path

from tyre_node.cli import UserError

HELP = "cross-validate the learned fusion on simulator plants, manoeuvre families and roads it has not seen"

EPILOG = """\
For each plant (a simulated "real" tyre that differs from the node's), the suite writes one simulator
bag per (manoeuvre, road) cell of the size's grid, then trains the fusion once per fold: one
manoeuvre family left out, and one road left out. Every model (pacejka, brush, linear, sigmoid,
refit: the fold's refit MF alone, compared but not a "best single" candidate, and fused) is scored
on the left-out bags: RMSE, excess RMSE over the plant's sensor-noise floor, the
dissertation accuracy per bag and pooled, and the ratios of the acceptance rule (issue 16). Every
bag is also recorded without road_friction, and every fold is scored on its test bags' copies too
(unknown road friction; --train-on-hidden also trains on half of the copies). Writes eval.md, eval.json and
eval_ratios.png into --output (bags under --output/bags).

sizes:
  full   3 plants x (3 families + 3 roads) = 18 folds, 8 s bags (make eval; ~15 min on 2 cores)
  medium 3 plants x (3 families + 3 roads) = 18 folds, 4 s bags, a shorter training (iteration)
  small  2 plants x (2 families + 2 roads) = 8 folds, 2.5 s bags, tiny network (the test; ~1 min)

examples:
  tyre eval                                  # the full suite into out/eval
  tyre eval --size small -o /tmp/eval        # a quick look
  tyre eval --plants other_tyre --seed 3     # one plant, another seed
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from tyre_node.cli.train import add_slip_arguments
    from tyre_node.fusion.evaluate import PLANTS, SIZES
    from tyre_node.fusion.refit import DEFAULT_REFIT, REFIT_CHOICES
    from tyre_node.physics.wheel import RELAXATIONS

    parser.add_argument("--size", choices=tuple(SIZES), default="full", help="suite size (default full)")
    parser.add_argument("-o", "--output", type=Path, default=Path("out/eval"), metavar="DIR",
                        help="report folder (default out/eval)")
    parser.add_argument("--seed", type=int, default=0, metavar="N",
                        help="seed of the bags and the training (default 0)")
    parser.add_argument("--plants", nargs="+", choices=tuple(PLANTS), default=None, metavar="PLANT",
                        help=f"plants to run (default: the size's; choose from {', '.join(PLANTS)})")
    parser.add_argument("--train-on-hidden", action="store_true",
                        help="also train each fold on the copies without road_friction of half its cells "
                             "(measured to hurt the observed folds; see fusion/evaluate.py)")
    parser.add_argument("--refit", choices=REFIT_CHOICES, default=DEFAULT_REFIT,
                        help="the Magic Formula refit each fold's network sits on, fitted on the fold's training "
                             "bags (`tyre fit` presets; none: the base MF; default %(default)s)")
    add_slip_arguments(parser)
    parser.add_argument("--relaxation", choices=RELAXATIONS, default=None,
                        help="the wheel evaluator's slip relaxation the bags are replayed with: linear (sigma0 = "
                             "K/C) or nonlinear (chord relaxation length, low-speed fade, inputs ramped between "
                             "samples; physics/wheel.py; it changes force/brush too; default: the profile's "
                             "transient.relaxation)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar and no per-fold lines")


def run(args: argparse.Namespace) -> int:
    from tyre_node.fusion.evaluate import SIZES, run_suite, verdicts, write_report

    size = replace(SIZES[args.size], train_on_hidden=args.train_on_hidden, refit=args.refit,
                   refit_kappa=args.refit_kappa, relaxation=args.relaxation, relaxation_scale=args.relaxation_scale)
    out = args.output
    if out.exists() and not out.is_dir():
        raise UserError(f"{out} exists and is not a folder")
    if (out / "bags").exists() and any((out / "bags").iterdir()):
        raise UserError(f"{out / 'bags'} is not empty (bags of an earlier run); choose another --output or remove it")
    log = (lambda _m: None) if args.quiet else (lambda m: print(m, file=sys.stderr))
    result = run_suite(out, size, seed=args.seed, plants=args.plants, progress=not args.quiet, log=log)
    plants = f" --plants {' '.join(args.plants)}" if args.plants else ""
    hidden = " --train-on-hidden" if args.train_on_hidden else ""
    result.command = (f"tyre eval --size {args.size} -o {shlex.quote(str(out))} --seed {args.seed}{plants}{hidden}"
                      f" --refit {args.refit} --refit-kappa {args.refit_kappa}"
                      f" --relaxation-scale {args.relaxation_scale}"
                      + (f" --relaxation {args.relaxation}" if args.relaxation else ""))
    report = write_report(result, out)
    v = verdicts(result)
    print(f"{len(result.folds)} folds in {result.seconds:.0f} s; fusion loses in {len(v['losses'])} "
          f"fold-channels, misses the goal in {len(v['failures'])}; wrote {report}")
    return 0
