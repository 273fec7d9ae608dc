"""`tyre fit` on 1 M samples with the `scaling` preset: goal <= 2 minutes on this 2-core machine (issue 15).

The bags: simulator runs (the default plant mismatch, relaxation, sensor noise) recorded at 1 kHz,
4 wheels, 250 s in all = 1 M paired states, written once into bags/bench_fit/ (git-ignored) and
reused. Timed: the whole command (`tyre_node.cli.main.main(["fit", ...])`: replay of every bag in
2 processes, the staged fit on its 100 k-row subsamples, the RMSE of all rows before and after,
writing the .tir and its JSON; no report, which is plotting), its phases from the progress log,
and floors measured in the same run: one MF pass (Fx, Fy, Mz) over the 1 M rows, reading and
replaying the bags in one process, and per message on one bag, reading it in log-time and in
file order and decoding each type by mcap_ros2, rosbags and the direct readers the replay uses.
`python -m bench fit`; FIT_BENCH_REPEATS=3 for a median of three runs; FIT_BENCH_SCALING=1 also runs
the five short bags (280 k rows) and prints each phase per million rows (the linearity check).

Measured 2026-12-18 (`FIT_BENCH_REPEATS=3 FIT_BENCH_SCALING=1`, load average 4.4-6.0 on the 2 cores):
median 68.8 s (65.4, 70.0, 68.8 s; 45.2 s in one run at load 2.7-4.5), goal met. Median run: replay
47.0 s (2 processes), fit 16.4 s (passes 8.7 + 7.5), RMSE before/after 5.4 s. Per million rows at
280 k and 1 M rows: replay 41.3 and 47.0 s, RMSE 5.1 and 5.4 s; the fit, bounded by --max-samples,
17.3 and 16.4 s. Floors: reading + replaying in one process 41.3 s, one MF pass 1.0 s. Before
(2026-12-17, load 8-16): 454 s and 666 s, most of it the time-ordered read and mcap_ros2's decoding.
"""
from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

N_TARGET = 1_000_000
RATE_HZ = 1000.0
# (manoeuvre, seconds, seed, road): 250 s at 1 kHz x 4 wheels = 1 M states
RUNS = (("random", 120.0, 1, "dry"), ("random", 60.0, 2, "snow"), ("slalom", 30.0, 3, "dry"),
        ("braking", 10.0, 4, "dry"), ("acceleration", 10.0, 5, "dry"), ("step_steer", 10.0, 6, "dry"),
        ("braking", 10.0, 7, "snow"))
BAG_DIR = Path(__file__).resolve().parents[1] / "bags" / "bench_fit"


def _bags() -> list[Path]:
    from tyre_node.fusion.simbags import write_sim_bag

    done = BAG_DIR / "complete"
    if done.exists():
        return sorted(p for p in BAG_DIR.iterdir() if p.is_dir())
    BAG_DIR.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    paths = [write_sim_bag(BAG_DIR, m, d, s, r, rate=RATE_HZ) for m, d, s, r in RUNS]
    done.write_text("\n".join(p.name for p in paths) + "\n")
    print(f"(wrote the bench bags once, {time.perf_counter() - t:.0f} s, into {BAG_DIR})")
    return paths


def _floors(paths: list[Path]) -> tuple[float, float, int]:
    import numpy as np

    from tyre_node.cli.train import node_physics
    from tyre_node.fusion.dataset import load_bags

    model, rules, _, _ = node_physics(None)
    t = time.perf_counter()
    samples, _, _ = load_bags(paths, model, rules, jobs=1)
    read = time.perf_counter() - t
    op = samples.op
    t = time.perf_counter()
    model.mf.evaluate_with({"LMUX": 1.0}, ("Fx", "Fy", "Mz"), op["Fz"], samples.relaxed[:, 0],
                           samples.relaxed[:, 1], op["gamma"], op["phit"], op["Vx"], op["P"], None,
                           op["road_friction"])
    mf_pass = time.perf_counter() - t
    assert np.isfinite(samples.reference).all()
    return read, mf_pass, len(samples)


def _decoding(path: Path) -> dict[str, float]:
    """Microseconds per message of reading and decoding one bag's states and references, each way
    the replay could: the bag read in log-time order (mcap's indexed merge) or in file order, and
    each type decoded by mcap_ros2 (the bag reader's full decoder), rosbags' `deserialize_cdr` and
    the direct readers of `tyre_node.cdr` the replay uses."""
    from tyre_node.bag.reader import BagReader
    from tyre_node.bag.schema import typestore
    from tyre_node.cdr import decode_joint_state, decode_wrench_stamped

    reader = BagReader(path)
    us: dict[str, float] = {}
    for label, ordered in (("read, log-time order", True), ("read, file order", False)):
        t = time.perf_counter()
        messages = list(reader.messages(decode=False, ordered=ordered))
        us[label] = (time.perf_counter() - t) / len(messages) * 1e6
    by_type: dict[str, list] = {}
    for m in messages:
        by_type.setdefault(m.type_name, []).append(m)
    direct = {"sensor_msgs/msg/JointState": decode_joint_state,
              "geometry_msgs/msg/WrenchStamped": decode_wrench_stamped}
    store = typestore(*direct)
    for type_name, fast in direct.items():
        short = type_name.rsplit("/", 1)[-1]
        some = by_type[type_name]
        for label, decode in (("mcap_ros2", reader.decode),
                              ("rosbags", lambda m, t=type_name: store.deserialize_cdr(m.data, t)),
                              ("direct", lambda m, f=fast: f(m.data))):
            t = time.perf_counter()
            for m in some:
                decode(m)
            us[f"{short} {label}"] = (time.perf_counter() - t) / len(some) * 1e6
    return us


def _phases(summary: dict) -> str:
    """The run's phases from FITTED.json: replay, fit (per pass; the last pass per stage), RMSE, write."""
    seconds = summary["seconds"]
    passes = " + ".join(f"{t:.1f}" for t in summary["pass_seconds"])
    last = ", ".join(f"{s['name']} {s['seconds']:.1f}" for s in summary["stages"])
    rest = ", ".join(f"{phase} {t:.1f}" for phase, t in seconds.items() if phase not in ("replay", "fit"))
    return f"replay {seconds['replay']:.1f} s, fit {seconds['fit']:.1f} s (passes {passes}; last: {last}), {rest} s"


def _fit(paths: list[Path], out: Path) -> tuple[float, dict]:
    """One `tyre fit --params scaling` run: (wall seconds, its FITTED.json)."""
    import json

    from tyre_node.cli.main import main as tyre

    t = time.perf_counter()
    code = tyre(["fit", *map(str, paths), "-o", str(out), "--params", "scaling", "--no-report", "--quiet"])
    seconds = time.perf_counter() - t
    if code != 0:
        raise SystemExit(f"tyre fit exited {code}")
    return seconds, json.loads(out.with_suffix(".json").read_text())


def _scaling(paths: list[Path], full: dict, tmp: Path) -> str:
    """FIT_BENCH_SCALING=1: the same command on the five short bags (280 k states) against the
    full run, per phase in seconds per million rows: the replay and the RMSE passes must stay
    linear (about the same per row); the fit works on at most --max-samples rows per stage."""
    small = [p for p in paths if not p.name.startswith("random")]
    seconds, summary = _fit(small, tmp / "small.tir")
    lines = []
    for label, s in (("280 k", summary), ("1 M", full)):
        rows = s["rows"]["all"]
        per = ", ".join(f"{phase} {t / rows * 1e6:.1f}" for phase, t in s["seconds"].items()
                        if phase != "write and check")
        lines.append(f"{label} ({rows} rows): {per} s per M rows")
    return f"scaling ({seconds:.1f} s for the short bags): " + "; ".join(lines)


def main() -> None:
    paths = _bags()
    repeats = int(os.environ.get("FIT_BENCH_REPEATS", "1"))
    times, phases = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            seconds, summary = _fit(paths, Path(tmp) / f"fitted{i}.tir")
            times.append(seconds)
            phases.append(_phases(summary))
            print(f"run {i + 1}: {times[-1]:.1f} s: {phases[-1]}", flush=True)
        if os.environ.get("FIT_BENCH_SCALING"):
            print(_scaling(paths, summary, Path(tmp)), flush=True)
    read, mf_pass, n = _floors(paths)
    median = statistics.median(times)
    print(f"tyre fit --params scaling: {median:.1f} s for {n} samples (median of {repeats}; "
          f"{', '.join(f'{t:.1f}' for t in times)} s); goal <= 120 s on 2 cores "
          f"{'PASS' if median <= 120 and n >= N_TARGET * 0.99 else 'FAIL'}; "
          f"floors: reading + replaying the bags in 1 process {read:.1f} s, one MF pass (Fx, Fy, Mz) over all rows "
          f"{mf_pass:.1f} s ({n / mf_pass / 1e6:.2f} M rows/s)")
    decoding = _decoding(next(p for p in paths if p.name.startswith("slalom")))
    print("reading and decoding one bag (us per message): "
          + ", ".join(f"{label} {us:.2f}" for label, us in decoding.items()))


if __name__ == "__main__":
    main()
