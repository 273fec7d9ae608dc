"""`tyre demo`: the main job end to end on one machine, stage by stage, with visible progress.

1. physics   Magic Formula vs brush plots for the default tyre (no ROS);
2. sweep     the node on its own: a scripted slip sweep over DDS, the three forces per wheel;
3. record    the tyre node (recording, use_sim_time) and the simulator driving the training
             manoeuvres, with a live one-line summary per second from the node's /diagnostics;
4. train     `tyre train` on the bags just recorded (a child process; its progress bars show);
5. deploy    a fresh node, switched AT RUN TIME to the new checkpoint by SetParameters
             (fusion.checkpoint, then fusion.method=learned), the results checked;
6. evaluate  a held-out manoeuvre on a held-out road friction, recorded; the node's live
             per-model RMSE next to the trainer's offline evaluation of the same bag;
7. fit       `tyre fit` (scaling preset) on the training bags; a fresh node switched AT RUN TIME
             to the fitted .tir (pacejka.tir_file); the held-out legs again; base MF, refit MF
             and fused side by side, live and offline (`tyre_node/demo/fit.py`);
8. report    README.md + plots in the report folder, whose path is printed last.

Every child (node, trainer) runs in its own process group and is stopped in a `finally` (SIGINT,
then SIGTERM, then SIGKILL), and the simulator driver (a thread with its own rclpy context) is
stopped in one too, so a failure or Ctrl-C leaves no process behind.
Any failure stops the demo with a message naming the stage and a non-zero exit.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import random
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

HELP = "run the main job on the embedded default and write a report folder"

NAMESPACE = "/vehicle"
NODE_FQN = f"{NAMESPACE}/tyre_node"
MAX_LAG_S = 0.5           # the driver stays at most this far (sim time) ahead of the node's outputs
# The node's reader queues: under CPU contention it was measured to serve the reference topics
# less often than the state topics (references lagging seconds behind), so the queues must hold
# that lag (20000 samples = 100 s at 200 Hz) for the recording to stay complete.
NODE_QOS_DEPTH = 20000
MAX_LOST_SHARE = 0.01      # more of the published states missing from a recording fails the demo
LIVE_OFFLINE_TOLERANCE = 1e-4  # live and offline RMSE of the same bag must agree this well (relative)

# Training: the dissertation's manoeuvre families plus random excitation, on dry asphalt (mu 1.0)
# and packed snow (mu 0.35). Held out: wet asphalt (mu 0.7), a friction level never trained on,
# with a manoeuvre never trained on (sine with dwell) and straight braking (the Fx side).
TRAINING_LEGS: tuple[str, ...] = (
    "random:dry:30:1", "step_steer:dry::2", "braking:dry::3", "slalom:dry::4", "acceleration:dry::5",
    "random:snow:20:11", "step_steer:snow::12", "braking:snow::13", "slalom:snow::14")
HELD_OUT_LEGS: tuple[str, ...] = ("sine_with_dwell:wet::101", "braking:wet::103")
QUICK_TRAINING_LEGS: tuple[str, ...] = ("random:dry:5:1", "step_steer:snow:3:12")
QUICK_HELD_OUT_LEGS: tuple[str, ...] = ("sine_with_dwell:wet:3:101",)


class DemoError(RuntimeError):
    """A stage failed; the message says what and why (no traceback needed)."""


EPILOG = __doc__.split("\n\n", 1)[1]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=None,
                        help="report folder (default: out/demo-<YYYYmmdd-HHMMSS>)")
    parser.add_argument("--quick", action="store_true",
                        help="a shortened run (a few seconds per phase, few epochs) to check the plumbing")
    parser.add_argument("--rate", type=float, default=200.0, metavar="HZ",
                        help="simulator sample rate per wheel (default: %(default)s)")
    parser.add_argument("--realtime-factor", type=float, default=1.5, metavar="X",
                        help="simulated seconds per wall second while driving (default: %(default)s)")
    parser.add_argument("--epochs", type=int, default=None, metavar="N",
                        help="maximum training epochs (default: 80, --quick: 5)")
    parser.add_argument("--skip-intro", action="store_true",
                        help="leave out the first two stages (physics plots, node slip sweep)")


# ------------------------------------------------------------------------------------------ set-up
@dataclass
class Settings:
    out: Path
    profile: Path
    rate: float
    realtime_factor: float
    epochs: int
    training_legs: tuple[str, ...]
    held_out_legs: tuple[str, ...]
    quick: bool
    skip_intro: bool


def _settings(args: argparse.Namespace) -> Settings:
    from tyre_node.resources import ResourceNotFound, package_share
    if not (args.rate > 0 and math.isfinite(args.rate)):
        raise DemoError("--rate must be a positive number")
    if not (args.realtime_factor > 0 and math.isfinite(args.realtime_factor)):
        raise DemoError("--realtime-factor must be a positive number")
    epochs = args.epochs if args.epochs is not None else (5 if args.quick else 80)
    if epochs < 1:
        raise DemoError("--epochs must be >= 1")
    try:
        profile = package_share() / "config" / "tyre_node.yaml"
    except ResourceNotFound as exc:
        raise DemoError(str(exc)) from None
    out = (args.out or Path("out") / time.strftime("demo-%Y%m%d-%H%M%S")).resolve()
    return Settings(out, profile, args.rate, args.realtime_factor, epochs,
                    QUICK_TRAINING_LEGS if args.quick else TRAINING_LEGS,
                    QUICK_HELD_OUT_LEGS if args.quick else HELD_OUT_LEGS, args.quick, args.skip_intro)


def ros_environment() -> dict[str, str]:
    """The environment of this process and its children: DDS on loopback, a domain of its own."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"   # DDS traffic never leaves the machine
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(1, 100)))  # noqa: S311 — not a secret
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    os.environ.setdefault("MPLBACKEND", "Agg")
    os.environ["PYTHONUNBUFFERED"] = "1"
    return dict(os.environ)


class StageClock:
    """Prints each stage's title and elapsed time; keeps the times for the report."""

    def __init__(self, total: int) -> None:
        self.total, self.index, self.seconds, self.current = total, 0, {}, ""
        self.t0 = time.monotonic()

    @contextmanager
    def stage(self, name: str, title: str) -> Iterator[None]:
        self.index += 1
        self.current = name
        print(f"\n==> [{self.index}/{self.total}] {name}: {title}", flush=True)
        start = time.monotonic()
        try:
            yield
        except BaseException:
            self.seconds[name] = time.monotonic() - start
            print(f"    {name} failed after {self.seconds[name]:.1f} s", flush=True)
            raise
        self.seconds[name] = time.monotonic() - start
        print(f"    {name} done in {self.seconds[name]:.1f} s (total {time.monotonic() - self.t0:.1f} s)", flush=True)


# ------------------------------------------------------------------------------------------ children
def node_argv(profile: Path, record_dir: Path, extra: Sequence[str] = ()) -> list[str]:
    params = ["record.enabled:=true", f"record.dir:={record_dir}", "use_sim_time:=true",
              f"qos.depth:={NODE_QOS_DEPTH}", *extra]
    argv = [sys.executable, "-m", "tyre_node", "node", "--ros-args", "-r", f"__ns:={NAMESPACE}",
            "--params-file", str(profile)]
    for p in params:
        argv += ["-p", p]
    return argv


def start_node(children, monitor, s: Settings, name: str, record_dir: Path, env, extra: Sequence[str] = ()):
    from tyre_node.demo.procs import ChildProcess, wait_until
    node = children.start(ChildProcess(name, node_argv(s.profile, record_dir, extra), s.out / "logs" / f"{name}.log",
                                       env=env))
    recording = "not recording" if "record.enabled:=false" in extra else f"recording into {record_dir}"
    print(f"    started the tyre node (pid {node.pid}, namespace {NAMESPACE}, {recording})", flush=True)
    wait_until(monitor.node_ready, 60.0, "the tyre node's parameter services", [node])
    return node


def stop_node(children, monitor, node) -> None:
    from tyre_node.demo.procs import wait_until
    code, how = children.stop(node, grace_s=30.0)  # the recorder drains its queue on SIGINT
    if code != 0:
        raise DemoError(f"the tyre node did not stop cleanly ({how}, exit code {code}); log: {node.log_path}\n"
                        f"{node.log_tail()}")
    print(f"    stopped the tyre node cleanly ({how})", flush=True)
    # the next node must not be mistaken for this one: wait until its services have left the graph
    wait_until(lambda: not monitor.node_ready(), 10.0, "the stopped node's services to leave the ROS graph")


def drive_live(monitor, s: Settings, legs: Sequence[str], phase: str, node, checks=None,
               need_pairs: bool = False) -> tuple[dict, object]:
    """Run the driver with the live summary once per second until the node has processed every
    sample; returns (the driver's summary, the first /diagnostics that counts every sample)."""
    from tyre_node.demo.drive import DriveRun, parse_leg, plan_sim_seconds, schedule

    parsed = [parse_leg(leg) for leg in legs]
    sim_s = plan_sim_seconds(parsed, s.rate, 1.0, 0.0)
    # the /clock tail goes on until the demo has seen the node catch up, then stop()
    drive = DriveRun(parsed, s.rate, s.realtime_factor, NAMESPACE, tail_s=600.0, max_lag_s=MAX_LAG_S)
    labels = [p.label for p in parsed]
    print(f"    driving {len(parsed)} leg(s), {sim_s:.0f} s of simulation at {s.rate:g} Hz x "
          f"{s.realtime_factor:g} real time: {', '.join(labels)}", flush=True)
    try:
        drive.start()
        result, final = _drive_until_caught_up(drive, monitor, s, phase, labels, node, checks, need_pairs, sim_s)
    finally:
        drive.stop()
    drive.check_alive()
    (s.out / "logs").mkdir(parents=True, exist_ok=True)
    (s.out / "logs" / f"drive_{phase}.json").write_text(json.dumps(result, indent=1), encoding="utf-8")
    result["schedule"] = [{"label": p.leg.label, "start_s": p.start_s, "end_s": p.end_s(s.rate)}
                          for p in schedule(parsed, s.rate, 1.0)]
    return result, final


def _drive_until_caught_up(drive, monitor, s: Settings, phase: str, labels, node, checks, need_pairs: bool,
                           sim_s: float) -> tuple[dict, object]:
    ticker = _LiveTicker(monitor, phase, labels, node, checks)
    ticker.run_until(lambda: drive.summary is not None, 60.0 + 2.5 * sim_s / s.realtime_factor,
                     "the simulator driver to finish its plan", drive)
    result = dict(drive.summary)
    if not result["complete"]:
        raise DemoError(f"the simulator driver published only part of its plan: {result['legs']}")
    published = sum(leg["published"] for leg in result["legs"])
    late = sum(leg["late"] for leg in result["legs"])
    print(f"    the driver published {published} samples x 4 wheels in {result['wall_s']:.1f} s "
          f"({published / s.rate / result['wall_s']:.2f} x real time; {late} samples behind the pacing, "
          f"{result['waited_for_node_s']:.1f} s waiting for the node); waiting for the node to process them all",
          flush=True)

    def caught_up() -> bool:
        latest = monitor.latest(ticker.start)
        return latest is not None and len(latest.wheels) == 4 and all(
            w.inputs >= published and w.references >= published and (w.pairs >= published or not need_pairs)
            for w in latest.wheels.values())
    ticker.run_until(caught_up, 60.0, f"the node to report all {published} states and references per wheel in "
                     "/diagnostics (it could not keep up: lower --rate or --realtime-factor)", drive)
    return result, monitor.latest(ticker.start)


class _LiveTicker:
    """Prints the one-line live summary once per second while waiting for something."""

    def __init__(self, monitor, phase: str, labels: Sequence[str], node, checks) -> None:
        self.monitor, self.phase, self.labels, self.node, self.checks = monitor, phase, list(labels), node, checks
        self.start = time.monotonic()
        self.next_line = self.start + 1.0

    def run_until(self, predicate, timeout: float, what: str, drive) -> None:
        from tyre_node.demo.live import summary_line
        deadline = time.monotonic() + timeout
        while not predicate():
            self.node.check_alive()
            drive.check_alive()
            now = time.monotonic()
            if now > deadline:
                raise DemoError(f"timed out after {timeout:.0f} s waiting for {what}")
            latest = self.monitor.latest(self.start)
            if self.checks is not None:
                self.checks(latest)
            if now >= self.next_line:
                print(summary_line(now - self.start, self.phase, self.monitor.vehicle_state(self.start), latest,
                                   self.labels, self.monitor.latest_fused_std(now - 1.0)), flush=True)
                self.next_line += 1.0
            time.sleep(0.05)


def recordings(folder: Path) -> list[Path]:
    """Recording folders under `folder` that hold wheel states, oldest first."""
    from tyre_node.bag.reader import BagReader
    found = []
    for sub in sorted(p for p in folder.iterdir() if p.is_dir()):
        topics = BagReader(sub).topics
        if any(t.endswith("/state") and topics[t].count > 0 for t in topics):
            found.append(sub)
    return found


def check_recording(bags: Sequence[Path], published: int, wheels: int = 4) -> dict[str, int]:
    """Every bag closed cleanly and holding (nearly) every published state; per-topic counts."""
    from tyre_node.bag.reader import BagReader
    if not bags:
        raise DemoError("the node recorded no wheel states (no recording folder with states)")
    counts: dict[str, int] = {}
    for bag in bags:
        reader = BagReader(bag)
        if not reader.closed_cleanly:
            raise DemoError(f"the recording {bag} was not closed cleanly")
        for name, topic in reader.topics.items():
            counts[name] = counts.get(name, 0) + topic.count
    states = sum(v for k, v in counts.items() if k.endswith("/state"))
    expected = published * wheels
    lost = expected - states
    print(f"    recorded {states} of {expected} published wheel states ({lost} missing) in "
          f"{', '.join(b.name for b in bags)}", flush=True)
    if lost > MAX_LOST_SHARE * expected:
        raise DemoError(f"the node recorded only {states} of {expected} wheel states: it could not keep up; "
                        "lower --rate or --realtime-factor")
    return counts


def sha256_of(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def run_tool(children, name: str, argv: Sequence[str], env, timeout_s: float, output: Path) -> None:
    """A `tyre` subcommand as a child whose output is inherited (its tqdm bars show); it must exit 0
    and write `output`."""
    from tyre_node.demo.procs import ChildProcess
    print(f"    {' '.join(Path(argv[0]).name if i == 0 else a for i, a in enumerate(argv))}", flush=True)
    child = children.start(ChildProcess(name, argv, None, env=env))
    code = child.wait(timeout=timeout_s)
    children.stop(child)
    if code != 0:
        raise DemoError(f"tyre {argv[3]} failed with exit code {code} (its messages are above)")
    if not output.exists():
        raise DemoError(f"tyre {argv[3]} exited 0 but wrote no {output}")


def switch_parameters(monitor, changes: Sequence[tuple[str, object]]) -> dict:
    """SetParameters on the running node in order, each result checked, then confirmed by
    GetParameters; returns what GetParameters reports."""
    results = monitor.set_parameters(changes)
    for (name, value), result in zip(changes, results, strict=True):
        if not result.successful:
            raise DemoError(f"the node refused {name} = {value!r} at run time: {result.reason}")
    after = monitor.get_parameters([name for name, _ in changes])
    if after != dict(changes):
        raise DemoError(f"after the switch the node reports {after}, not {dict(changes)}")
    return after


def drive_held_out(children, monitor, s: Settings, phase: str, node, record_dir: Path, confirm,
                   confirmed: dict, what: str, provenance: tuple[str, str]) -> tuple[dict, object, list[Path]]:
    """The held-out legs on the switched node: `confirm` checks each /diagnostics (and fills
    `confirmed`) until one shows the switch; then the node is stopped, its recording checked and
    its provenance must hold `provenance` (key, sha256 of the file switched to).
    Returns (the driver's summary, the last /diagnostics, the recordings)."""
    from tyre_node.bag.reader import BagReader
    result, final = drive_live(monitor, s, s.held_out_legs, phase, node, checks=confirm, need_pairs=True)
    confirm(final)
    if not confirmed:
        raise DemoError(f"no /diagnostics from the node during the {what}")
    stop_node(children, monitor, node)
    bags = recordings(record_dir)
    check_recording(bags, sum(leg["published"] for leg in result["legs"]))
    key, sha = provenance
    named = BagReader(bags[-1]).provenance.get(key, "")
    if named != sha:
        raise DemoError(f"the {what}'s recording names {key}={named[:12]} in its provenance, not {sha[:12]}")
    return result, final, bags


def live_offline_agreement(diff: float, what: str) -> tuple[bool, str]:
    """Whether live and offline agree within LIVE_OFFLINE_TOLERANCE, printed; (agree, the verdict
    for the report)."""
    agree = math.isfinite(diff) and diff <= LIVE_OFFLINE_TOLERANCE

    def verdict(word: str) -> str:
        return f"{100 * diff:.3f} % ({word} within {100 * LIVE_OFFLINE_TOLERANCE:g} %)"
    print(f"\n    {what}: largest relative difference {verdict('agree' if agree else 'DISAGREE')}", flush=True)
    return agree, verdict("agree" if agree else "**disagree**")


def print_indented(text: str) -> None:
    print("\n".join("    " + line for line in text.splitlines()), flush=True)


# ------------------------------------------------------------------------------------------ stages
def stage_record(children, monitor, s: Settings, env, report) -> tuple[list[Path], dict]:
    from tyre_node.demo.report import legs_markdown, plot_live_error
    record_dir = s.out / "bags" / "train"
    node = start_node(children, monitor, s, "node-record", record_dir, env)
    since = time.monotonic()
    result, _ = drive_live(monitor, s, s.training_legs, "train", node)
    stop_node(children, monitor, node)
    bags = recordings(record_dir)
    published = sum(leg["published"] for leg in result["legs"])
    counts = check_recording(bags, published)
    history = monitor.history(since)
    legs = [(r["label"], r["start_s"], r["end_s"]) for r in result["schedule"]]
    plot = plot_live_error(s.out / "live_error_training.png", history,
                           "Live RMSE while recording the training data (node /diagnostics, 4 wheels)", legs,
                           "window: the node's last diagnostics.rmse_window = 1000 pairs per wheel "
                           f"({1000 / s.rate:.0f} s at {s.rate:g} Hz); fused = the profile's fusion.method")
    report.add("Stage 3: recording the training manoeuvres", "\n".join([
        f"Node `{NODE_FQN}` with `record.enabled:=true`, `use_sim_time:=true`; the simulator driver "
        f"(`tyre_node.demo.drive.DriveRun`, a thread of the demo) at {s.rate:g} Hz, "
        f"real-time factor {s.realtime_factor:g}.", "",
        legs_markdown(result["legs"]), "",
        f"Recorded {sum(v for k, v in counts.items() if k.endswith('/state'))} wheel states of "
        f"{4 * published} published into {', '.join(f'`{b.relative_to(s.out)}`' for b in bags)}.", "",
        f"![live error, training]({plot.name})" if plot else "(no diagnostics received)"]))
    return bags, result


def stage_train(children, s: Settings, env, bags: Sequence[Path], report) -> Path:
    checkpoint = s.out / "fusion" / "demo_fusion.safetensors"
    argv = [sys.executable, "-m", "tyre_node", "train", *map(str, bags), "-o", str(checkpoint),
            "--profile", str(s.profile), "--epochs", str(s.epochs)]
    run_tool(children, "trainer", argv, env, 120.0 if s.quick else 420.0, checkpoint)
    info = json.loads(checkpoint.with_suffix(".json").read_text(encoding="utf-8"))
    figures = sorted(checkpoint.parent.glob("*.png"))
    report.add("Stage 4: training the fusion network", "\n".join([
        f"`tyre train` on the recorded bags, at most {s.epochs} epochs: checkpoint "
        f"`{checkpoint.relative_to(s.out)}` (sha256 {sha256_of(checkpoint)[:12]}...), best epoch "
        f"{info.get('training', {}).get('best_epoch')}; the trainer's own report: "
        f"[fusion/report.md](fusion/report.md) (evaluated on {info.get('metrics', {}).get('data', '?')}).", "",
        *[f"![{p.stem}](fusion/{p.name})" for p in figures]]))
    return checkpoint


def stage_deploy(children, monitor, s: Settings, env, checkpoint: Path, report):
    record_dir = s.out / "bags" / "held_out"
    # the live RMSE window covers the whole held-out run, so it compares with the offline metrics
    # the checkpoint was just trained into the demo's output folder: the node may load model files only
    # from its profile's folder, the package share and model_dirs (set at start, read-only)
    node = start_node(children, monitor, s, "node-serve", record_dir, env,
                      ["diagnostics.rmse_window:=1000000", f"model_dirs:={checkpoint.parent}"])
    before = monitor.get_parameters(["fusion.method", "fusion.checkpoint"])
    changes = [("fusion.checkpoint", str(checkpoint)), ("fusion.method", "learned")]
    print(f"    node serves fused = {before['fusion.method']} (checkpoint {before['fusion.checkpoint'] or 'none'}); "
          "SetParameters "
          + ", ".join(f"{k} = {v}" for k, v in changes), flush=True)
    after = switch_parameters(monitor, changes)
    sha = sha256_of(checkpoint)
    print(f"    switched at run time: fusion.method = learned, checkpoint sha256 {sha[:12]}... "
          "(both SetParameters results successful)", flush=True)
    report.add("Stage 5: switching the running node to the new checkpoint", "\n".join([
        f"A fresh node (fused = `{before['fusion.method']}`, checkpoint `{before['fusion.checkpoint']}` "
        "from the profile) got, through the SetParameters service "
        f"`{NODE_FQN}/set_parameters`, in this order: " + ", ".join(f"`{k}` = `{v}`" for k, v in changes) +
        ". Both results: successful. GetParameters afterwards: " + ", ".join(f"`{k}` = `{v}`" for k, v in after.items())
        + f". Checkpoint sha256 `{sha}`; /diagnostics and the held-out bag's provenance confirm it (stage 6)."]))
    return node, sha


@dataclass
class HeldOut:
    """Stage 6's outcome, which stage 7 sets its rows beside."""
    bags: list[Path]
    final: object          # the node's last DiagSample
    rows: list             # demo.report.Row per model


def stage_evaluate(children, monitor, s: Settings, env, node, checkpoint: Path, sha: str, report) -> HeldOut:
    from tyre_node.demo.report import (
        comparison_markdown,
        comparison_rows,
        comparison_text,
        headline,
        max_live_offline_diff,
        offline_evaluation,
        per_wheel_markdown,
        plot_live_error,
    )
    record_dir = s.out / "bags" / "held_out"
    since = time.monotonic()
    confirmed: dict[str, str] = {}

    def confirm_switch(latest) -> None:
        if confirmed or latest is None or not latest.node:
            return
        method, ckpt = latest.node.get("fusion_method"), latest.node.get("checkpoint_sha256", "")
        if method != "learned" or not sha.startswith(ckpt or "-"):
            raise DemoError(f"/diagnostics show fusion_method={method}, checkpoint_sha256={ckpt}: "
                            f"not the learned checkpoint {sha[:12]}")
        confirmed.update(method=method, checkpoint_sha256=ckpt)
        print(f"    /diagnostics confirm: fusion_method = {method}, checkpoint_sha256 = {ckpt}", flush=True)

    result, final, bags = drive_held_out(children, monitor, s, "held-out", node, record_dir, confirm_switch,
                                         confirmed, "held-out drive", ("checkpoint_sha256", sha))
    print("    offline evaluation of the held-out bag (trainer replay + metrics) ...", flush=True)
    offline = offline_evaluation(bags, checkpoint, s.profile)
    rows = comparison_rows(final, offline)
    legs = ", ".join(r["label"] for r in result["schedule"])
    print(f"\n    held-out {legs}: RMSE over all 4 wheels, live window {sum(w.window for w in final.wheels.values())} "
          f"pairs, offline {offline.samples} samples\n")
    print_indented(comparison_text(rows, "learned"))
    diff = max_live_offline_diff(rows)
    report.headline = headline(rows, legs)
    agree, verdict = live_offline_agreement(diff, "live vs offline")
    history = monitor.history(since)
    plot = plot_live_error(s.out / "live_error_held_out.png", history,
                           f"Live RMSE on the held-out run ({legs}), fused = learned",
                           [(r["label"], r["start_s"], r["end_s"]) for r in result["schedule"]],
                           "window: the whole run (diagnostics.rmse_window = 1000000), so each point is the RMSE "
                           "since the start")
    (s.out / "held_out_metrics.json").write_text(json.dumps(
        {"bags": [str(b) for b in bags], "offline": offline.metrics, "offline_replay": offline.replay,
         "live": {r.model: r.live for r in rows},
         "max_live_offline_rel_diff": diff}, indent=1, default=str), encoding="utf-8")
    report.add("Stage 6: held-out manoeuvre and friction — live vs offline", "\n".join([
        f"Held out: {legs}; the training legs were {', '.join(f'`{x}`' for x in s.training_legs)} "
        "(the road friction and the sine-with-dwell manoeuvre are not in the training data). "
        f"The node served fused = learned; its recording `{bags[-1].relative_to(s.out)}` names checkpoint sha256 "
        f"`{sha[:12]}...` in its provenance.", "",
        "RMSE over all four wheels. *Live*: the node's last /diagnostics (window = the whole run). "
        "*Offline*: the trainer's replay of the recorded bag through the same physics and its metrics "
        "(`tyre_node.fusion.dataset.load_bags`, `fusion.train.baseline_predictions`, `fusion.metrics`). "
        "The node serves only pacejka, brush and the selected fused method live.", "",
        comparison_markdown(rows, "learned"), "",
        f"Largest live/offline relative difference: {verdict}.", "",
        "Per wheel:", "", per_wheel_markdown(final, offline), "",
        "All offline metrics (trainer's table):", "", offline.table_markdown, "",
        f"![live error, held out]({plot.name})" if plot else ""]))
    if not agree:
        raise DemoError(f"live and offline RMSE of the same bag differ by {100 * diff:.2f} % "
                        f"(> {100 * LIVE_OFFLINE_TOLERANCE:g} %): the node and the trainer disagree")
    return HeldOut(bags, final, rows)


def stage_physics(s: Settings, report) -> None:
    from tyre_node.demo.physics import run_physics_demo
    folder = run_physics_demo(s.out / "physics")
    report.add("Stage 1: Magic Formula vs brush model (default tyre)",
               "\n".join(f"![{p.stem}](physics/{p.name})" for p in sorted(folder.glob("*.png"))))


def stage_sweep(children, monitor, s: Settings, env, report) -> None:
    from tyre_node.demo.sweep import format_table, run_sweep
    node = start_node(children, monitor, s, "node-sweep", s.out / "bags" / "sweep", env,
                      extra=["record.enabled:=false", "fusion.method:=linear"])
    rows = run_sweep(monitor, node)
    print(format_table(rows, "linear"), flush=True)
    stop_node(children, monitor, node)
    report.add("Stage 2: the node on its own — scripted slip sweep", "```\n" + format_table(rows, "linear") + "\n```")


# ------------------------------------------------------------------------------------------ run
def run(args: argparse.Namespace) -> int:
    try:
        s = _settings(args)
    except DemoError as exc:
        print(f"tyre demo: error: {exc}", file=sys.stderr)
        return 2
    env = ros_environment()
    from tyre_node.demo.report import ReportData, write_markdown
    s.out.mkdir(parents=True, exist_ok=True)
    report = ReportData(s.out, settings={
        "report folder": f"`{s.out}`", "ROS_DOMAIN_ID": env["ROS_DOMAIN_ID"],
        "ROS_AUTOMATIC_DISCOVERY_RANGE": env["ROS_AUTOMATIC_DISCOVERY_RANGE"], "profile": f"`{s.profile}`",
        "sample rate": f"{s.rate:g} Hz per wheel", "real-time factor": f"{s.realtime_factor:g}",
        "training legs": ", ".join(f"`{leg}`" for leg in s.training_legs),
        "held-out legs": ", ".join(f"`{leg}`" for leg in s.held_out_legs), "max epochs": s.epochs,
        "mode": "quick" if s.quick else "full"})
    print(f"tyre demo: report folder {s.out}\n  ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} "
          f"ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, namespace {NAMESPACE}, {s.rate:g} Hz x {s.realtime_factor:g} "
          f"real time{', QUICK mode' if s.quick else ''}", flush=True)
    clock = StageClock(6 if s.skip_intro else 8)
    code = 0
    try:
        code = _stages(s, env, clock, report)
    except KeyboardInterrupt:
        report.failed = f"interrupted in stage {clock.current}"
        print(f"\ntyre demo: interrupted in stage {clock.current}; stopped every child process", file=sys.stderr)
        code = 130
    except Exception as exc:  # noqa: BLE001 - every failure ends in one clear message and exit 1
        from tyre_node.demo.procs import ChildFailed
        known = isinstance(exc, (DemoError, ChildFailed, TimeoutError))
        report.failed = f"stage {clock.current}: {exc}"
        print(f"\ntyre demo: FAILED in stage {clock.current}: {exc}", file=sys.stderr)
        if not known:
            import traceback
            traceback.print_exc()
        code = 1
    report.stage_seconds = dict(clock.seconds)
    path = write_markdown(report)
    total = time.monotonic() - clock.t0
    print("\nwall time per stage: " + ", ".join(f"{k} {v:.1f} s" for k, v in clock.seconds.items())
          + f"; total {total:.1f} s", flush=True)
    print(f"{'demo finished' if code == 0 else 'demo FAILED'}; report folder: {s.out}\n  {path}", flush=True)
    return code


def _stages(s: Settings, env, clock: StageClock, report) -> int:
    from tyre_node.demo.live import DemoMonitor
    from tyre_node.demo.procs import Children

    if not s.skip_intro:
        with clock.stage("physics", "Magic Formula vs brush model for the default tyre"):
            stage_physics(s, report)
    with Children() as children, DemoMonitor(NAMESPACE) as monitor:
        if not s.skip_intro:
            with clock.stage("sweep", "the node alone: scripted slip sweep over DDS, three forces per wheel"):
                stage_sweep(children, monitor, s, env, report)
        with clock.stage("record", "node + simulator driving the training manoeuvres (live summary per second)"):
            bags, _ = stage_record(children, monitor, s, env, report)
        with clock.stage("train", "fusion network from the bags just recorded"):
            checkpoint = stage_train(children, s, env, bags, report)
        with clock.stage("deploy", "fresh node switched to the new checkpoint at run time (SetParameters)"):
            node, sha = stage_deploy(children, monitor, s, env, checkpoint, report)
        with clock.stage("evaluate", "held-out manoeuvre and friction: live vs offline per-model error"):
            held_out = stage_evaluate(children, monitor, s, env, node, checkpoint, sha, report)
        with clock.stage("fit", "tyre fit on the training bags; node switched to the fitted .tir; held-out again"):
            from tyre_node.demo.fit import stage_fit
            stage_fit(children, monitor, s, env, bags, held_out, report)
    with clock.stage("report", "report folder"):
        report.add("Files", "\n".join([
            "- `README.md` this report; `held_out_metrics.json` the stage-6 numbers, `fit_metrics.json` stage 7's;",
            "- `bags/train/`, `bags/held_out/`, `bags/fit/` the node's recordings (`tyre bag info <folder>`);",
            "- `fit/` the fitted .tir, its JSON, report and PNGs, and `refit_profile.yaml` naming it;",
            "- `fusion/` the checkpoint, its JSON metadata, the trainer's report.md and PNGs;",
            "- `logs/` the node and driver logs and the driver's per-leg summaries;",
            "- `physics/` stage 1 plots; `live_error_*.png` the node's live error over time."]))
    return 0

