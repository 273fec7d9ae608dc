"""`tyre train`: refit the learned fusion from recorded bags and write checkpoint + report."""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from tyre_node import contract
from tyre_node.cli import UserError

HELP = "train the learned fusion network from recorded bags (writes a checkpoint and a report)"

EPILOG = """\
Each bag is a recording folder (or .mcap file) holding %s and
%s. Every wheel's states are replayed in stamp order through the
same physics the node runs with --profile (default: the package's config/tyre_node.yaml), then
paired with their references by stamp. The --val bags are held out: the report evaluates
pacejka, brush, linear, sigmoid and fused on them. Writes NAME.safetensors, NAME.json, and
report.md + PNGs into the output's folder.

examples:
  tyre train bags/run1 bags/run2 --val bags/wet_sine -o config/fusion/mine.safetensors
  torchrun --nproc-per-node 2 -m tyre_node train bags/run1 -o out/ddp.safetensors
  tyre train --sim-default -o config/fusion/default.safetensors   # the shipped checkpoint
""" % (contract.state_topic("<w>", "<ns>"), contract.reference_topic("<w>", "<ns>"))


def add_slip_arguments(parser: argparse.ArgumentParser) -> None:
    """`--refit-kappa` and `--relaxation-scale`, for `tyre train` and `tyre eval` alike."""
    from tyre_node.fusion.refit import DEFAULT_REFIT_KAPPA, REFIT_KAPPA_CHOICES
    from tyre_node.fusion.relaxation_scale import DEFAULT_SCALE, SCALE_CHOICES

    parser.add_argument("--refit-kappa", choices=REFIT_KAPPA_CHOICES, default=DEFAULT_REFIT_KAPPA,
                        help="the slip ratio the refit MF is evaluated at: the state's kinematic kappa or the "
                             "relaxed kappa' the wheel evaluator carries (fusion/refit.py; default %(default)s)")
    parser.add_argument("--relaxation-scale", choices=SCALE_CHOICES, default=DEFAULT_SCALE,
                        help="fit: one factor per direction on the relaxation lengths of the slips the fused force "
                             "sees, chosen on the training bags by the refit MF (the node then carries a second slip "
                             "state for it; force/pacejka and force/brush keep the tyre's lengths); none: the tyre's "
                             "lengths (fusion/relaxation_scale.py; default %(default)s)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from tyre_node.fusion.features import DEFAULT_ASYMMETRY_PRIOR, DEFAULT_MEMBERS
    from tyre_node.fusion.refit import DEFAULT_REFIT, REFIT_CHOICES

    parser.add_argument("bags", nargs="*", type=Path, metavar="BAG", help="training bags (folders or .mcap files)")
    parser.add_argument("--val", nargs="+", type=Path, default=[], metavar="BAG",
                        help="held-out evaluation bags (never trained on)")
    parser.add_argument("--profile", type=Path, default=None, metavar="FILE",
                        help="node params file whose physics to replay through (default: config/tyre_node.yaml)")
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="NAME.safetensors",
                        help="checkpoint to write (NAME.json and report.md go next to it)")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="seed of split, init and shuffles (default 0)")
    parser.add_argument("--epochs", type=int, default=200, metavar="N", help="maximum epochs (default 200)")
    parser.add_argument("--patience", type=int, default=15, metavar="N",
                        help="early stopping: epochs without validation improvement (default 15)")
    parser.add_argument("--batch-size", type=int, default=512, metavar="N", help="global batch size (default 512)")
    parser.add_argument("--lr", type=float, default=3e-3, metavar="X", help="Adam learning rate (default 3e-3)")
    parser.add_argument("--hidden", default="32,32", metavar="A,B", help="hidden layer widths (default 32,32)")
    parser.add_argument("--members", type=int, default=DEFAULT_MEMBERS, metavar="K",
                        help=f"ensemble members; their spread gives force/fused_std (default {DEFAULT_MEMBERS})")
    parser.add_argument("--asymmetry-prior", type=float, default=DEFAULT_ASYMMETRY_PRIOR, metavar="X",
                        help="weight of the asymmetric heads' squared weights in the loss: how strongly the "
                             "correction is held odd in slip (0: no prior; default %(default)s)")
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"),
                        help="auto: CUDA when present, else CPU (default)")
    parser.add_argument("--no-report", action="store_true", help="skip report.md and the PNGs")
    parser.add_argument("--unmeasured", nargs="+", default=[], choices=contract.FORCE_CHANNELS, metavar="CH",
                        help="reference channels (Fx, Fy, Mz) the bags do not measure: left out of the loss and "
                             "metrics, the fused force is the Magic Formula's for them. A channel that is NaN or "
                             "exactly zero in every training sample is detected and treated so anyway. (The fused "
                             "Fz, Mx and My are always the Magic Formula's.)")
    parser.add_argument("--refit", choices=REFIT_CHOICES, default=DEFAULT_REFIT,
                        help="first refit the Magic Formula on the training bags with this `tyre fit` preset "
                             "(identifiability rules: names the data do not pin down stay at base), then train the "
                             "network on top of the refit MF; the checkpoint carries the fitted values "
                             "(none: the network sits on the base MF; default %(default)s)")
    add_slip_arguments(parser)
    parser.add_argument("--sim-default", action="store_true",
                        help="first write the default checkpoint's simulator bags (see tyre_node/fusion/"
                             "simbags.py DEFAULT_TRAINING/DEFAULT_EVALUATION) into --sim-dir and train on them")
    parser.add_argument("--sim-dir", type=Path, default=Path("bags/sim_default"), metavar="DIR",
                        help="where --sim-default writes its bags (default bags/sim_default)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def node_physics(profile: Path | None, tir: Path | None = None) -> tuple[Any, Any, Any, str]:
    """`core.profiles.node_physics` with its errors as user errors of this command."""
    from tyre_node.core.models import ModelBuildError
    from tyre_node.core.params import ConfigError
    from tyre_node.core.profiles import node_physics as profile_physics

    try:
        return profile_physics(profile, tir)
    except (ConfigError, ModelBuildError) as err:
        raise UserError(str(err)) from None


MAX_TRAIN_WIDTH = 1024  # 8 layers of 1024 keep the checkpoint (29 MB) under the loader's size limit


def _hidden(text: str) -> tuple[int, ...]:
    """--hidden as widths, within what the checkpoint loader accepts (so a run never fails at its end)."""
    from tyre_node.fusion.checkpoint import MAX_HIDDEN_LAYERS

    try:
        sizes = tuple(int(t) for t in text.split(","))
    except ValueError:
        raise UserError(f"--hidden must be comma-separated integers, got {text!r}") from None
    if not 1 <= len(sizes) <= MAX_HIDDEN_LAYERS or any(s < 1 or s > MAX_TRAIN_WIDTH for s in sizes):
        raise UserError(f"--hidden takes 1..{MAX_HIDDEN_LAYERS} widths of 1..{MAX_TRAIN_WIDTH} each, got {text!r}")
    return sizes


def check_bags(paths: list[Path], what: str) -> None:
    for p in paths:
        if not p.exists():
            raise UserError(f"{what} bag {p} does not exist")


def run(args: argparse.Namespace) -> int:
    from tyre_node.bag.reader import BagError
    from tyre_node.fusion.checkpoint import MAX_CHECKPOINT_BYTES, MAX_MEMBERS, CheckpointError, network_bytes
    from tyre_node.fusion.train import TrainConfig, TrainJob, rank, run_training

    if args.output.suffix != ".safetensors":
        raise UserError(f"the output must end in .safetensors, got {args.output}")
    train_bags, val_bags = list(args.bags), list(args.val)
    if args.sim_default:
        from tyre_node.fusion.simbags import write_default_bags

        train_bags, val_bags = write_default_bags(args.sim_dir, progress=not args.quiet)
    if not train_bags:
        raise UserError("give at least one training bag (or --sim-default)")
    check_bags(train_bags, "training")
    check_bags(val_bags, "evaluation")
    if args.epochs < 1 or args.patience < 1 or args.batch_size < 1 or not args.lr > 0:
        raise UserError("--epochs, --patience and --batch-size must be >= 1 and --lr > 0")
    if not 1 <= args.members <= MAX_MEMBERS or not args.asymmetry_prior >= 0:
        raise UserError(f"--members must be 1..{MAX_MEMBERS} and --asymmetry-prior >= 0")
    size = network_bytes(_hidden(args.hidden), args.members)
    if size > MAX_CHECKPOINT_BYTES * 0.9:   # the rest of the file is small; the loader refuses more
        raise UserError(f"--hidden {args.hidden} with --members {args.members} makes a {size / 2**20:.0f} MiB "
                        f"checkpoint, over the loader's {MAX_CHECKPOINT_BYTES / 2**20:.0f} MiB limit; "
                        "use fewer members or narrower layers")
    model, rules, tyre, profile = node_physics(args.profile)
    config = TrainConfig(seed=args.seed, max_epochs=args.epochs, patience=args.patience,
                         batch_size=args.batch_size, learning_rate=args.lr, hidden=_hidden(args.hidden),
                         members=args.members, asymmetry_prior=args.asymmetry_prior,
                         device=args.device, progress=not args.quiet, refit=args.refit,
                         refit_kappa=args.refit_kappa, relaxation_scale=args.relaxation_scale)
    job = TrainJob(train_bags=train_bags, output=args.output, model=model, tyre=tyre, rules=rules,
                   eval_bags=val_bags, config=config, report=not args.no_report, profile=profile,
                   unmeasured=tuple(args.unmeasured))
    try:
        outcome = run_training(job)
    except (BagError, CheckpointError, ValueError, OSError) as err:
        raise UserError(str(err)) from None
    finally:
        _leave_process_group()
    if rank() == 0:
        _print_summary(outcome)
    return 0


def _leave_process_group() -> None:
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def _print_summary(outcome: Any) -> None:
    from tyre_node.fusion.report import acceptance_ratios

    print(f"held-out data: {outcome.held_out_label} ({len(outcome.held_out)} samples)")
    print(f"{'model':<8} {'Fx RMSE':>9} {'Fy RMSE':>9} {'Mz RMSE':>9}   (N, N, N m)")
    def cell(value: float | None, digits: int) -> str:
        return f"{'unmeas.':>9}" if value is None else f"{value:9.{digits}f}"

    for name, per in outcome.metrics.items():
        print(f"{name:<8} {cell(per['Fx']['rmse'], 1)} {cell(per['Fy']['rmse'], 1)} {cell(per['Mz']['rmse'], 2)}")
    for ch, r in acceptance_ratios(outcome.metrics).items():
        print(f"{ch}: fused / best single = {r['vs_best_single']:.3f}, / linear = {r['vs_linear']:.3f}, "
              f"/ sigmoid = {r['vs_sigmoid']:.3f}")
    print(f"wrote {outcome.checkpoint} and {outcome.checkpoint.with_suffix('.json').name}"
          + (f", {outcome.report}" if outcome.report else ""))
