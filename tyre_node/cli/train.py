"""`tyre train`: refit the learned fusion from recorded bags and write checkpoint + report."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

HELP = "train the learned fusion network from recorded bags (writes a checkpoint and a report)"

EPILOG = """\
Each bag is a recording folder (or .mcap file) holding <ns>/wheels/<w>/state and
<ns>/wheels/<w>/force/reference. Every wheel's states are replayed in stamp order through the
same physics the node runs with --profile (default: the package's config/tyre_node.yaml), then
paired with their references by stamp. The --val bags are held out: the report evaluates
pacejka, brush, linear, sigmoid and fused on them. Writes NAME.safetensors, NAME.json, and
report.md + PNGs into the output's folder.

examples:
  tyre train bags/run1 bags/run2 --val bags/wet_sine -o config/fusion/mine.safetensors
  torchrun --nproc-per-node 2 -m tyre_node train bags/run1 -o out/ddp.safetensors
  tyre train --sim-default -o config/fusion/default.safetensors   # the shipped checkpoint
"""


class UserError(Exception):
    """A problem with the command line or its files: reported without a traceback."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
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
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"),
                        help="auto: CUDA when present, else CPU (default)")
    parser.add_argument("--no-report", action="store_true", help="skip report.md and the PNGs")
    parser.add_argument("--sim-default", action="store_true",
                        help="first write the default checkpoint's simulator bags (see tyre_node/fusion/"
                             "simbags.py DEFAULT_TRAINING/DEFAULT_EVALUATION) into --sim-dir and train on them")
    parser.add_argument("--sim-dir", type=Path, default=Path("bags/sim_default"), metavar="DIR",
                        help="where --sim-default writes its bags (default bags/sim_default)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def _flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def read_profile(path: Path) -> dict[str, Any]:
    """The parameter values of a ROS params YAML file (every node section's ros__parameters)."""
    import yaml

    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise UserError(f"cannot read profile {path}: {err.strerror or err}") from None
    except yaml.YAMLError as err:
        raise UserError(f"profile {path} is not valid YAML: {err}") from None
    if not isinstance(doc, dict):
        raise UserError(f"profile {path}: expected '/**: ros__parameters: ...'")
    values: dict[str, Any] = {}
    for section in doc.values():
        if isinstance(section, dict) and isinstance(section.get("ros__parameters"), dict):
            values.update(_flatten(section["ros__parameters"]))
    if not values:
        raise UserError(f"profile {path}: no ros__parameters section")
    return values


def node_physics(profile: Path | None, tir: Path | None = None) -> tuple[Any, Any, Any, str]:
    """(WheelModel, StateRules, TyreProperties, profile path) exactly as the node builds them: the
    profile's `defaults.*` resolved against the .tir and its `bad_input.*` limits. `tir` replaces
    the profile's `pacejka.tir_file` (as `-p pacejka.tir_file:=...` would)."""
    from tyre_node.fusion.dataset import StateRules
    from tyre_node.resources import ResourceNotFound, package_share
    from tyre_node.ros.models import ModelBuildError, build_physics, resolved_defaults
    from tyre_node.ros.params import ConfigError, config_from_values

    if profile is None:
        try:
            profile = package_share() / "config" / "tyre_node.yaml"
        except ResourceNotFound as err:
            raise UserError(str(err)) from None
    profile = profile.expanduser().resolve()
    values = read_profile(profile)
    values["fusion.method"] = "pacejka"  # the trainer needs the physics only, never the old fusion
    if tir is not None:
        values["pacejka.tir_file"] = str(Path(tir).expanduser().resolve())
    try:
        cfg = config_from_values(values)
        physics = build_physics(cfg, [profile.parent])
    except (ConfigError, ModelBuildError) as err:
        raise UserError(f"profile {profile}: {err}") from None
    rules = StateRules(resolved_defaults(cfg, physics.tyre), cfg.limits)
    return physics.wheel_model, rules, physics.tyre, str(profile)


def _hidden(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(t) for t in text.split(","))
    except ValueError:
        raise UserError(f"--hidden must be comma-separated integers, got {text!r}") from None
    if not sizes or any(s < 1 or s > 1024 for s in sizes):
        raise UserError(f"--hidden widths must be 1..1024, got {text!r}")
    return sizes


def _check_bags(paths: list[Path], what: str) -> None:
    for p in paths:
        if not p.exists():
            raise UserError(f"{what} bag {p} does not exist")


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except UserError as err:
        print(f"tyre train: error: {err}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    from tyre_node.bag.reader import BagError
    from tyre_node.fusion.checkpoint import CheckpointError
    from tyre_node.fusion.train import TrainConfig, TrainJob, rank, run_training

    if args.output.suffix != ".safetensors":
        raise UserError(f"the output must end in .safetensors, got {args.output}")
    train_bags, val_bags = list(args.bags), list(args.val)
    if args.sim_default:
        from tyre_node.fusion.simbags import write_default_bags

        train_bags, val_bags = write_default_bags(args.sim_dir, progress=not args.quiet)
    if not train_bags:
        raise UserError("give at least one training bag (or --sim-default)")
    _check_bags(train_bags, "training")
    _check_bags(val_bags, "evaluation")
    if args.epochs < 1 or args.patience < 1 or args.batch_size < 1 or not args.lr > 0:
        raise UserError("--epochs, --patience and --batch-size must be >= 1 and --lr > 0")
    model, rules, tyre, profile = node_physics(args.profile)
    config = TrainConfig(seed=args.seed, max_epochs=args.epochs, patience=args.patience,
                         batch_size=args.batch_size, learning_rate=args.lr, hidden=_hidden(args.hidden),
                         device=args.device, progress=not args.quiet)
    job = TrainJob(train_bags=train_bags, output=args.output, model=model, tyre=tyre, rules=rules,
                   eval_bags=val_bags, config=config, report=not args.no_report, profile=profile)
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
    for name, per in outcome.metrics.items():
        print(f"{name:<8} {per['Fx']['rmse']:9.1f} {per['Fy']['rmse']:9.1f} {per['Mz']['rmse']:9.2f}")
    for ch, r in acceptance_ratios(outcome.metrics).items():
        print(f"{ch}: fused / best single = {r['vs_best_single']:.3f}, / linear = {r['vs_linear']:.3f}, "
              f"/ sigmoid = {r['vs_sigmoid']:.3f}")
    print(f"wrote {outcome.checkpoint} and {outcome.checkpoint.with_suffix('.json').name}"
          + (f", {outcome.report}" if outcome.report else ""))
