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
             and fused side by side, live and offline;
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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

HELP = "run the main job on the embedded default and write a report folder"

NAMESPACE = "/vehicle"
NODE_FQN = f"{NAMESPACE}/tyre_node"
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

FIT_PRESET = "scaling"
FIT_MAX_SAMPLES = 20_000         # residual rows per stage of `tyre fit` (its run time is ~linear in it)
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


def say(text: str) -> None:
    """A line of the demo's progress, indented under its stage's title."""
    print("\n".join("    " + line for line in text.splitlines()), flush=True)


def sha256_of(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def check_recording(folder: Path, published: int) -> tuple[list[Path], int]:
    """The recordings under `folder` that hold wheel states, oldest first, each closed cleanly and
    together holding (nearly) every published state of the 4 wheels; (them, the states they hold)."""
    from tyre_node.bag.reader import BagReader
    bags, states = [], 0
    for sub in sorted(p for p in folder.iterdir() if p.is_dir()):
        reader = BagReader(sub)
        held = sum(t.count for name, t in reader.topics.items() if name.endswith("/state"))
        if held and not reader.closed_cleanly:
            raise DemoError(f"the recording {sub} was not closed cleanly")
        bags, states = (bags + [sub], states + held) if held else (bags, states)
    if not bags:
        raise DemoError("the node recorded no wheel states (no recording folder with states)")
    expected = 4 * published
    say(f"recorded {states} of {expected} published wheel states ({expected - states} missing) in "
        f"{', '.join(b.name for b in bags)}")
    if expected - states > MAX_LOST_SHARE * expected:
        raise DemoError(f"the node recorded only {states} of {expected} wheel states: it could not keep up; "
                        "lower --rate or --realtime-factor")
    return bags, states


def live_offline_agreement(diff: float, what: str) -> tuple[bool, str]:
    """Whether live and offline agree within LIVE_OFFLINE_TOLERANCE, printed; (agree, the verdict
    for the report)."""
    agree = math.isfinite(diff) and diff <= LIVE_OFFLINE_TOLERANCE

    def verdict(word: str) -> str:
        return f"{100 * diff:.3f} % ({word} within {100 * LIVE_OFFLINE_TOLERANCE:g} %)"
    say(f"\n{what}: largest relative difference {verdict('agree' if agree else 'DISAGREE')}")
    return agree, verdict("agree" if agree else "**disagree**")


@dataclass
class HeldOut:
    """A drive of the held-out legs on a switched node: what the stages report."""
    result: dict           # the driver's summary, with the legs' schedule
    final: Any             # the node's last DiagSample
    bags: list[Path]
    rows: list = field(default_factory=list)   # demo.report.Row per model

    @property
    def legs(self) -> str:
        return ", ".join(r["label"] for r in self.result["schedule"])


class Demo:
    """What every stage works with: the settings, the children, the monitor, the report, and the
    stages' results (the training bags, the checkpoint, the held-out run)."""

    def __init__(self, s: Settings, env: dict[str, str], children: Any, monitor: Any, report: Any) -> None:
        self.s, self.env, self.children, self.monitor, self.report = s, env, children, monitor, report
        self.train_bags: list[Path] = []
        self.checkpoint = Path()
        self.node: Any = None          # the node stage 5 switched, which stage 6 drives
        self.held_out: Any = None      # stage 6's HeldOut, which stage 7 sets its rows beside

    # ------------------------------------------------------------------ children
    def start_node(self, name: str, record_dir: Path, extra: Sequence[str] = ()) -> Any:
        from tyre_node.demo.procs import ChildProcess, wait_until
        params = ["record.enabled:=true", f"record.dir:={record_dir}", "use_sim_time:=true",
                  f"qos.depth:={NODE_QOS_DEPTH}", *extra]
        argv = [sys.executable, "-m", "tyre_node", "node", "--ros-args", "-r", f"__ns:={NAMESPACE}",
                "--params-file", str(self.s.profile), *(a for p in params for a in ("-p", p))]
        node = self.children.start(ChildProcess(name, argv, self.s.out / "logs" / f"{name}.log", env=self.env))
        recording = "not recording" if "record.enabled:=false" in extra else f"recording into {record_dir}"
        say(f"started the tyre node (pid {node.pid}, namespace {NAMESPACE}, {recording})")
        wait_until(self.monitor.parameters.ready, 60.0, "the tyre node's parameter services", [node])
        return node

    def stop_node(self, node: Any) -> None:
        from tyre_node.demo.procs import wait_until
        code, how = self.children.stop(node, grace_s=30.0)  # the recorder drains its queue on SIGINT
        if code != 0:
            raise DemoError(f"the tyre node did not stop cleanly ({how}, exit code {code}); log: {node.log_path}\n"
                            f"{node.log_tail()}")
        say(f"stopped the tyre node cleanly ({how})")
        # the next node must not be mistaken for this one: wait until its services have left the graph
        wait_until(lambda: not self.monitor.parameters.ready(), 10.0,
                   "the stopped node's services to leave the ROS graph")

    def run_tool(self, name: str, argv: Sequence[str], timeout_s: float, output: Path) -> None:
        """A `tyre` subcommand as a child whose output is inherited (its tqdm bars show); it must exit 0
        and write `output`."""
        from tyre_node.demo.procs import ChildProcess
        say(" ".join(Path(argv[0]).name if i == 0 else a for i, a in enumerate(argv)))
        child = self.children.start(ChildProcess(name, argv, None, env=self.env))
        code = child.wait(timeout=timeout_s)
        self.children.stop(child)
        if code != 0:
            raise DemoError(f"tyre {argv[3]} failed with exit code {code} (its messages are above)")
        if not output.exists():
            raise DemoError(f"tyre {argv[3]} exited 0 but wrote no {output}")

    # ------------------------------------------------------------------ driving
    def drive(self, legs: Sequence[str], phase: str, node: Any, checks: Callable[[Any], None] | None = None,
              need_pairs: bool = False) -> tuple[dict, Any]:
        """Run the driver with the live summary once per second until the node has processed every
        sample; returns (the driver's summary, the first /diagnostics that counts every sample)."""
        from tyre_node.demo.drive import DriveRun, parse_leg
        from tyre_node.demo.live import summary_line

        s, monitor = self.s, self.monitor
        drive = DriveRun([parse_leg(leg) for leg in legs], s.rate, s.realtime_factor, NAMESPACE)
        labels = [p.leg.label for p in drive.plan]
        sim_s = drive.plan[-1].end_s(s.rate)
        say(f"driving {len(labels)} leg(s), {sim_s:.0f} s of simulation at {s.rate:g} Hz x "
            f"{s.realtime_factor:g} real time: {', '.join(labels)}")
        start = time.monotonic()
        next_line = start + 1.0

        def wait_for(predicate: Callable[[], bool], timeout: float, what: str) -> None:
            nonlocal next_line
            deadline = time.monotonic() + timeout
            while not predicate():
                node.check_alive()
                drive.check_alive()
                now = time.monotonic()
                if now > deadline:
                    raise DemoError(f"timed out after {timeout:.0f} s waiting for {what}")
                latest = monitor.latest(start)
                if checks is not None:
                    checks(latest)
                if now >= next_line:
                    print(summary_line(now - start, phase, drive.vehicle_state(), latest, labels,
                                       monitor.latest_fused_std(now - 1.0)), flush=True)
                    next_line += 1.0
                time.sleep(0.05)

        try:
            drive.start()
            wait_for(lambda: drive.summary is not None, 60.0 + 2.5 * sim_s / s.realtime_factor,
                     "the simulator driver to finish its plan")
            result = dict(drive.summary or {})
            if not result["complete"]:
                raise DemoError(f"the simulator driver published only part of its plan: {result['legs']}")
            result["published"] = published = sum(leg["published"] for leg in result["legs"])
            say(f"the driver published {published} samples x 4 wheels in {result['wall_s']:.1f} s "
                f"({published / s.rate / result['wall_s']:.2f} x real time; "
                f"{sum(leg['late'] for leg in result['legs'])} samples behind the pacing, "
                f"{result['waited_for_node_s']:.1f} s waiting for the node); waiting for the node to process them all")

            def caught_up() -> bool:
                latest = monitor.latest(start)
                return latest is not None and len(latest.wheels) == 4 and all(
                    latest.value(w, "inputs") >= published and latest.value(w, "references") >= published
                    and (latest.value(w, "reference_pairs") >= published or not need_pairs) for w in latest.wheels)
            wait_for(caught_up, 60.0, f"the node to report all {published} states and references per wheel in "
                     "/diagnostics (it could not keep up: lower --rate or --realtime-factor)")
        finally:
            drive.stop()
        drive.check_alive()
        (s.out / "logs").mkdir(parents=True, exist_ok=True)
        (s.out / "logs" / f"drive_{phase}.json").write_text(json.dumps(result, indent=1), encoding="utf-8")
        result["schedule"] = [{"label": p.leg.label, "start_s": p.start_s, "end_s": p.end_s(s.rate)}
                              for p in drive.plan]
        return result, monitor.latest(start)

    # ------------------------------------------------------------------ switching and held-out runs
    def serve(self, name: str, record_dir: Path, model_dir: Path,
              changes: Sequence[tuple[str, Any]]) -> tuple[Any, dict[str, Any], dict[str, Any]]:
        """A fresh node whose live RMSE window covers a whole run (so it compares with the offline
        metrics), allowed to load model files from `model_dir` (model_dirs is read-only once it
        runs), switched at run time by SetParameters in the order of `changes`, each result checked,
        then confirmed by GetParameters: (the node, fusion.* before, the changed values after)"""
        node = self.start_node(name, record_dir, ["diagnostics.rmse_window:=1000000", f"model_dirs:={model_dir}"])
        before = self.monitor.parameters.get(["fusion.method", "fusion.checkpoint"])
        for (key, value), result in zip(changes, self.monitor.parameters.set(changes, timeout=20.0), strict=True):
            if not result.successful:
                raise DemoError(f"the node refused {key} = {value!r} at run time: {result.reason}")
        after = self.monitor.parameters.get([key for key, _ in changes])
        if after != dict(changes):
            raise DemoError(f"after the switch the node reports {after}, not {dict(changes)}")
        return node, before, after

    def drive_held_out(self, node: Any, phase: str, record_dir: Path, expect: dict[str, str], shown: Sequence[str],
                       provenance: tuple[str, str]) -> HeldOut:
        """The held-out legs on the switched node: the first /diagnostics of the node must show the
        `expect`ed values (`shown` printed), then the node is stopped, its recording checked, and its
        provenance must hold `provenance` (key, sha256 of the file switched to)."""
        from tyre_node.bag.reader import BagReader
        confirmed: list[str] = []

        def confirm(latest: Any) -> None:
            if confirmed or latest is None or not latest.node:
                return
            if any(latest.node.get(k) != v for k, v in expect.items()):
                raise DemoError(f"/diagnostics show {', '.join(f'{k}={latest.node.get(k)}' for k in expect)}: "
                                f"not {', '.join(f'{k}={v}' for k, v in expect.items())}")
            confirmed.append(", ".join(f"{k} = {latest.node.get(k)}" for k in shown))
            say(f"/diagnostics confirm: {confirmed[0]}")

        result, final = self.drive(self.s.held_out_legs, phase, node, checks=confirm, need_pairs=True)
        confirm(final)
        if not confirmed:
            raise DemoError(f"no /diagnostics from the node during the {phase} drive")
        self.stop_node(node)
        bags, _ = check_recording(record_dir, result["published"])
        key, sha = provenance
        named = BagReader(bags[-1]).provenance.get(key, "")
        if named != sha:
            raise DemoError(f"the {phase} drive's recording names {key}={named[:12]} in its provenance, "
                            f"not {sha[:12]}")
        return HeldOut(result, final, bags)

    def live_plot(self, name: str, since: float, title: str, result: dict, note: str) -> str:
        """The live error plot of the run since `since` as a report line."""
        from tyre_node.demo.report import plot_live_error
        legs = [(r["label"], r["start_s"], r["end_s"]) for r in result["schedule"]]
        plot = plot_live_error(self.s.out / f"live_error_{name}.png", self.monitor.history(since), title, legs, note)
        return f"![live error, {name.replace('_', ' ')}]({plot.name})" if plot else "(no diagnostics received)"


# ------------------------------------------------------------------------------------------ stages
def stage_physics(d: Demo) -> None:
    from tyre_node.demo.physics import run_physics_demo
    folder = run_physics_demo(d.s.out / "physics")
    d.report.add("Stage 1: Magic Formula vs brush model (default tyre)",
                 *(f"![{p.stem}](physics/{p.name})" for p in sorted(folder.glob("*.png"))))


def stage_sweep(d: Demo) -> None:
    from tyre_node.demo.sweep import run_sweep
    node = d.start_node("node-sweep", d.s.out / "bags" / "sweep", extra=["record.enabled:=false",
                                                                         "fusion.method:=linear"])
    text = run_sweep(d.monitor, node, "linear")
    print(text, flush=True)
    d.stop_node(node)
    d.report.add("Stage 2: the node on its own — scripted slip sweep", "```\n" + text + "\n```")


def stage_record(d: Demo) -> None:
    from tyre_node.demo.report import table
    s, record_dir = d.s, d.s.out / "bags" / "train"
    node = d.start_node("node-record", record_dir)
    since = time.monotonic()
    result, _ = d.drive(s.training_legs, "train", node)
    d.stop_node(node)
    d.train_bags, states = check_recording(record_dir, result["published"])
    plot = d.live_plot("training", since, "Live RMSE while recording the training data (node /diagnostics, 4 wheels)",
                       result, "window: the node's last diagnostics.rmse_window = 1000 pairs per wheel "
                       f"({1000 / s.rate:.0f} s at {s.rate:g} Hz); fused = the profile's fusion.method")
    d.report.add(
        "Stage 3: recording the training manoeuvres",
        f"Node `{NODE_FQN}` with `record.enabled:=true`, `use_sim_time:=true`; the simulator driver "
        f"(`tyre_node.demo.drive.DriveRun`, a thread of the demo) at {s.rate:g} Hz, "
        f"real-time factor {s.realtime_factor:g}.", "",
        table(["leg", "sim start [s]", "samples", "published", "paced late"],
              [[r["label"], f"{r['start_s']:.2f}", str(r["samples"]), str(r["published"]), str(r["late"])]
               for r in result["legs"]]), "",
        f"Recorded {states} wheel states of {4 * result['published']} published into "
        f"{', '.join(f'`{b.relative_to(s.out)}`' for b in d.train_bags)}.", "",
        plot)


def stage_train(d: Demo) -> None:
    s = d.s
    d.checkpoint = s.out / "fusion" / "demo_fusion.safetensors"
    d.run_tool("trainer", [sys.executable, "-m", "tyre_node", "train", *map(str, d.train_bags), "-o",
                           str(d.checkpoint), "--profile", str(s.profile), "--epochs", str(s.epochs)],
               120.0 if s.quick else 420.0, d.checkpoint)
    info = json.loads(d.checkpoint.with_suffix(".json").read_text(encoding="utf-8"))
    d.report.add(
        "Stage 4: training the fusion network",
        f"`tyre train` on the recorded bags, at most {s.epochs} epochs: checkpoint "
        f"`{d.checkpoint.relative_to(s.out)}` (sha256 {sha256_of(d.checkpoint)[:12]}...), best epoch "
        f"{info.get('training', {}).get('best_epoch')}; the trainer's own report: "
        f"[fusion/report.md](fusion/report.md) (evaluated on {info.get('metrics', {}).get('data', '?')}).", "",
        *(f"![{p.stem}](fusion/{p.name})" for p in sorted(d.checkpoint.parent.glob("*.png"))))


def stage_deploy(d: Demo) -> None:
    changes = [("fusion.checkpoint", str(d.checkpoint)), ("fusion.method", "learned")]
    d.node, before, after = d.serve("node-serve", d.s.out / "bags" / "held_out", d.checkpoint.parent, changes)
    sha = sha256_of(d.checkpoint)
    say(f"node serves fused = {before['fusion.method']} (checkpoint {before['fusion.checkpoint'] or 'none'}); "
        "SetParameters " + ", ".join(f"{k} = {v}" for k, v in changes))
    say(f"switched at run time: fusion.method = learned, checkpoint sha256 {sha[:12]}... "
        "(both SetParameters results successful)")
    d.report.add(
        "Stage 5: switching the running node to the new checkpoint",
        f"A fresh node (fused = `{before['fusion.method']}`, checkpoint `{before['fusion.checkpoint']}` "
        "from the profile) got, through the SetParameters service "
        f"`{NODE_FQN}/set_parameters`, in this order: " + ", ".join(f"`{k}` = `{v}`" for k, v in changes) +
        ". Both results: successful. GetParameters afterwards: " + ", ".join(f"`{k}` = `{v}`" for k, v in after.items())
        + f". Checkpoint sha256 `{sha}`; /diagnostics and the held-out bag's provenance confirm it (stage 6).")


def stage_evaluate(d: Demo) -> None:
    from tyre_node.demo.report import (
        OFFLINE_MODELS,
        comparison_rows,
        headline,
        offline_evaluation,
        per_wheel_markdown,
        rows_table,
    )
    s, sha, since = d.s, sha256_of(d.checkpoint), time.monotonic()
    run = d.drive_held_out(d.node, "held-out", s.out / "bags" / "held_out",
                           {"fusion_method": "learned", "checkpoint_sha256": sha[:12]},
                           ("fusion_method", "checkpoint_sha256"), ("checkpoint_sha256", sha))
    say("offline evaluation of the held-out bag (trainer replay + metrics) ...")
    offline = offline_evaluation(run.bags, d.checkpoint, s.profile)
    run.rows = comparison_rows(run.final, offline)
    say(f"\nheld-out {run.legs}: RMSE over all 4 wheels, live window "
        f"{sum(run.final.window(w) for w in run.final.wheels)} pairs, offline {offline.samples} samples\n")
    say(rows_table(run.rows, markdown=False))
    diff = max((r.rel_diff() for r in run.rows if math.isfinite(r.rel_diff())), default=math.nan)
    d.report.headline = headline(run.rows, run.legs)
    agree, verdict = live_offline_agreement(diff, "live vs offline")
    plot = d.live_plot("held_out", since, f"Live RMSE on the held-out run ({run.legs}), fused = learned", run.result,
                       "window: the whole run (diagnostics.rmse_window = 1000000), so each point is the RMSE "
                       "since the start")
    (s.out / "held_out_metrics.json").write_text(json.dumps(
        {"bags": [str(b) for b in run.bags], "offline": offline.metrics, "offline_replay": offline.replay,
         "live": {m: r.live for m, r in zip(OFFLINE_MODELS, run.rows, strict=True)},
         "max_live_offline_rel_diff": diff}, indent=1, default=str), encoding="utf-8")
    d.report.add(
        "Stage 6: held-out manoeuvre and friction — live vs offline",
        f"Held out: {run.legs}; the training legs were {', '.join(f'`{x}`' for x in s.training_legs)} "
        "(the road friction and the sine-with-dwell manoeuvre are not in the training data). "
        f"The node served fused = learned; its recording `{run.bags[-1].relative_to(s.out)}` names checkpoint "
        f"sha256 `{sha[:12]}...` in its provenance.", "",
        "RMSE over all four wheels. *Live*: the node's last /diagnostics (window = the whole run). "
        "*Offline*: the trainer's replay of the recorded bag through the same physics and its metrics "
        "(`tyre_node.fusion.dataset.load_bags`, `fusion.train.baseline_predictions`, `fusion.metrics`). "
        "The node serves only pacejka, brush and the selected fused method live.", "",
        rows_table(run.rows, markdown=True), "",
        f"Largest live/offline relative difference: {verdict}.", "",
        "Per wheel:", "", per_wheel_markdown(run.final, offline), "",
        "All offline metrics (trainer's table):", "", offline.table_markdown, "", plot)
    if not agree:
        raise DemoError(f"live and offline RMSE of the same bag differ by {100 * diff:.2f} % "
                        f"(> {100 * LIVE_OFFLINE_TOLERANCE:g} %): the node and the trainer disagree")
    d.held_out = run


def stage_fit(d: Demo) -> None:
    """`tyre fit` on the training bags (stage 6's bag as `--val`), then a fresh node switched to the
    fitted file at run time (`fusion.method` pacejka first: the stage-4 checkpoint corrects the base
    tyre and the node refuses it with another one; `pacejka.transient` true: the slips the fit was
    made at), the held-out legs again, and the table: base MF of stage 6, base MF at the relaxed
    slips (the like-for-like baseline), the refit, and stage 6's fused."""
    from tyre_node.demo.report import Row, replay, rmse, rows_table, table
    from tyre_node.fusion.features import fxfymz
    s, stage6 = d.s, d.held_out
    fitted, max_samples = s.out / "fit" / "fitted.tir", QUICK_FIT_MAX_SAMPLES if s.quick else FIT_MAX_SAMPLES
    d.run_tool("fitter", [sys.executable, "-m", "tyre_node", "fit", *map(str, d.train_bags), "--val",
                          *map(str, stage6.bags), "--profile", str(s.profile), "--params", FIT_PRESET, "-o",
                          str(fitted), "--max-samples", str(max_samples), *(["--passes", "1"] if s.quick else [])],
               120.0 if s.quick else 240.0, fitted)
    summary = json.loads(fitted.with_suffix(".json").read_text(encoding="utf-8"))
    profile = fitted.parent / "refit_profile.yaml"
    profile.write_text(REFIT_PROFILE.format(name=profile.name, tir=fitted.name), encoding="utf-8")
    values = {p["name"]: p["value"] for p in summary["parameters"] if p["status"] == "fitted"}
    say("fitted: " + (", ".join(f"{k} {v:.4f}" for k, v in values.items()) or "nothing"))
    changes: list[tuple[str, Any]] = [("fusion.method", "pacejka"), ("pacejka.transient", True),
                                      ("pacejka.tir_file", str(fitted))]
    node, _, _ = d.serve("node-fit", s.out / "bags" / "fit", fitted.parent, changes)
    sha = sha256_of(fitted)
    say("switched at run time: " + ", ".join(f"{k} = {v}" for k, v in changes)
        + f" (sha256 {sha[:12]}...; every SetParameters result successful)")
    run = d.drive_held_out(node, "fit", s.out / "bags" / "fit", {"tir_sha256": sha[:12], "pacejka_transient": "True"},
                           ("tir", "tir_sha256", "pacejka_transient"), ("tir_sha256", sha))
    say("offline replay of the refit recording (base and refit MF at the relaxed slips) ...")

    def offline_mf(tir: Path | None) -> dict[str, float]:
        samples, _, _ = replay(run.bags[-1:], profile, tir)
        return rmse(fxfymz(samples.pacejka) - fxfymz(samples.reference))

    held = summary.get("held_out") or {}

    def fit_col(name: str) -> dict[str, float] | None:
        return {c: held[name][c]["rmse"] for c in ("Fx", "Fy", "Mz")} if name in held else None

    base, fused = stage6.rows[0], stage6.rows[-1]
    rows = [Row("base MF (stage 6)", base.live, base.offline),
            Row("base MF, relaxed slips", None, offline_mf(Path(summary["base"])), fit_col("base MF")),
            Row("refit MF, relaxed slips", {c: run.final.combined_rmse("pacejka", c) for c in ("Fx", "Fy", "Mz")},
                offline_mf(None), fit_col("refit MF")),
            Row("fused (learned, stage 6)", fused.live, fused.offline)]
    say(f"\nheld-out {run.legs}, RMSE over all 4 wheels (offline: the replay, all rows; tyre fit: its --val "
        "table, rows at |Vx| >= 5 m/s):\n")
    say(rows_table(rows, markdown=False))
    diff = rows[2].rel_diff()
    agree, verdict = live_offline_agreement(diff, "refit MF live vs offline")
    (s.out / "fit_metrics.json").write_text(json.dumps(
        {"fitted": str(fitted), "values": values, "bags": [str(b) for b in run.bags],
         "rows": [{"model": r.label, "live": r.live, "offline": r.offline, "tyre_fit": r.fit_table} for r in rows],
         "max_live_offline_rel_diff": diff}, indent=1), encoding="utf-8")
    d.report.add(
        "Stage 7: refitting the Magic Formula and switching the node to it",
        f"`tyre fit` (preset `{FIT_PRESET}`, at most {max_samples} rows "
        f"per stage) on the training bags, with the stage-6 bag as `--val`: [`fit/fitted.tir`](fit/fitted.tir) "
        f"(sha256 `{sha[:12]}...`), its report [fit/fitted_report.md](fit/fitted_report.md), and "
        "[`fit/refit_profile.yaml`](fit/refit_profile.yaml), a profile naming it "
        "(`tyre train BAGS --profile fit/refit_profile.yaml` trains a fusion on top of the refit).", "",
        table(["name", "base", "fitted", "95 % CI", "status"],
              [[p["name"], f"{p['base']:.6g}", f"{p['value']:.6g}", f"{p['ci95'][0]:.4g} .. {p['ci95'][1]:.4g}",
                p["status"]] for p in summary.get("parameters", [])]), "",
        f"A fresh node `{NODE_FQN}` was switched at run time by SetParameters: "
        + ", ".join(f"`{k}` = `{v}`" for k, v in changes) + "; /diagnostics and the recording "
        f"`{run.bags[-1].relative_to(s.out)}` name the fitted file. Then the held-out legs ({run.legs}) again.", "",
        "RMSE over all four wheels. *Live*: the node's last /diagnostics (the whole run). *Offline replay*: "
        "the recording replayed through the node's physics (`load_bags`), all rows. *tyre fit*: its held-out "
        "table on the stage-6 bag, rows at |Vx| >= 5 m/s (the fit's `--min-speed`). The base MF of stage 6 "
        "runs on the kinematic slips (`pacejka.transient: false`, the default profile); the fit is made, and "
        "the refit served, at the relaxed slips, so the row *base MF, relaxed slips* is the like-for-like "
        "baseline. The fused row is stage 4's learned fusion on the base MF (a fusion trained on the refit "
        "needs another training run: `tyre train --profile fit/refit_profile.yaml`).", "",
        rows_table(rows, markdown=True), "",
        f"Refit MF live vs offline: largest relative difference {verdict}.", "",
        *(f"![{p.stem}](fit/{p.name})" for p in sorted(fitted.parent.glob(f"{fitted.stem}_*.png"))))
    if not agree:
        raise DemoError(f"the refit MF's live and offline RMSE differ by {100 * diff:.2f} % "
                        f"(> {100 * LIVE_OFFLINE_TOLERANCE:g} %): the node and the replay disagree")


def stage_report(d: Demo) -> None:
    d.report.add(
        "Files",
        "- `README.md` this report; `held_out_metrics.json` the stage-6 numbers, `fit_metrics.json` stage 7's;",
        "- `bags/train/`, `bags/held_out/`, `bags/fit/` the node's recordings (`tyre bag info <folder>`);",
        "- `fit/` the fitted .tir, its JSON, report and PNGs, and `refit_profile.yaml` naming it;",
        "- `fusion/` the checkpoint, its JSON metadata, the trainer's report.md and PNGs;",
        "- `logs/` the node and driver logs and the driver's per-leg summaries;",
        "- `physics/` stage 1 plots; `live_error_*.png` the node's live error over time.")


INTRO = [("physics", "Magic Formula vs brush model for the default tyre", stage_physics),
         ("sweep", "the node alone: scripted slip sweep over DDS, three forces per wheel", stage_sweep)]
STAGES = [("record", "node + simulator driving the training manoeuvres (live summary per second)", stage_record),
          ("train", "fusion network from the bags just recorded", stage_train),
          ("deploy", "fresh node switched to the new checkpoint at run time (SetParameters)", stage_deploy),
          ("evaluate", "held-out manoeuvre and friction: live vs offline per-model error", stage_evaluate),
          ("fit", "tyre fit on the training bags; node switched to the fitted .tir; held-out again", stage_fit),
          ("report", "report folder", stage_report)]


# ------------------------------------------------------------------------------------------ run
def run(args: argparse.Namespace) -> int:
    try:
        s = _settings(args)
    except DemoError as exc:
        print(f"tyre demo: error: {exc}", file=sys.stderr)
        return 2
    env = ros_environment()
    from tyre_node.demo.live import DemoMonitor
    from tyre_node.demo.procs import ChildFailed, Children
    from tyre_node.demo.report import ReportData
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
    stages = STAGES if s.skip_intro else INTRO + STAGES
    clock = StageClock(len(stages))
    code = 0
    try:
        with Children() as children, DemoMonitor(NAMESPACE) as monitor:
            demo = Demo(s, env, children, monitor, report)
            for name, title, stage in stages:
                with clock.stage(name, title):
                    stage(demo)
    except KeyboardInterrupt:
        report.failed = f"interrupted in stage {clock.current}"
        print(f"\ntyre demo: interrupted in stage {clock.current}; stopped every child process", file=sys.stderr)
        code = 130
    except Exception as exc:  # noqa: BLE001 - every failure ends in one clear message and exit 1
        report.failed = f"stage {clock.current}: {exc}"
        print(f"\ntyre demo: FAILED in stage {clock.current}: {exc}", file=sys.stderr)
        if not isinstance(exc, (DemoError, ChildFailed, TimeoutError)):
            import traceback
            traceback.print_exc()
        code = 1
    report.stage_seconds = dict(clock.seconds)
    path = report.write()
    total = time.monotonic() - clock.t0
    print("\nwall time per stage: " + ", ".join(f"{k} {v:.1f} s" for k, v in clock.seconds.items())
          + f"; total {total:.1f} s", flush=True)
    print(f"{'demo finished' if code == 0 else 'demo FAILED'}; report folder: {s.out}\n  {path}", flush=True)
    return code
