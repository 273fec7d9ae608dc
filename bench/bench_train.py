"""Trainer benchmarks: replay throughput (states/s through the node's physics, goal >= 500 k/s) and
training time for 1 M samples (goal <= 60 s on 2 cores), with floors measured in the same run."""
from __future__ import annotations

import statistics
import time

import numpy as np

N_REPLAY = 1_000_000
N_TRAIN = 1_000_000


def _median_time(fn, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def bench_replay() -> None:
    from tyre_node.physics.wheel import WheelModel, replay
    from tyre_node.resources import default_tir_path

    model = WheelModel.from_tir(default_tir_path())
    rng = np.random.default_rng(0)
    t = np.arange(N_REPLAY) * 0.001
    inputs = {"Fz": 4000 + 1500 * np.sin(0.7 * t),
              "kappa": 0.1 * np.sin(1.3 * t) + 0.01 * rng.standard_normal(N_REPLAY),
              "alpha": 0.1 * np.sin(0.9 * t), "gamma": np.full(N_REPLAY, 0.01), "Vx": np.full(N_REPLAY, 20.0),
              "road_friction": np.ones(N_REPLAY)}
    stamps = (t * 1e9).astype(np.int64)
    seconds = _median_time(lambda: replay(model, inputs, stamps))
    floor = _median_time(lambda: np.sin(inputs["kappa"]), repeats=5)
    print(f"replay: {N_REPLAY / seconds / 1e3:.0f} k states/s (median of 3, {N_REPLAY} states, one wheel, MF + "
          f"transient brush); goal >= 500 k/s; floor np.sin pass {N_REPLAY / floor / 1e6:.0f} M/s "
          f"(replay = {seconds / floor:.0f}x the floor)")


def bench_training() -> None:
    import torch

    from tyre_node.fusion.features import OPERATING_POINT, TyreConstants, build_features, force_scale
    from tyre_node.fusion.train import Arrays, TrainConfig, fit

    rng = np.random.default_rng(1)
    n = N_TRAIN
    op = {"Fz": rng.uniform(500, 8000, n), "kappa": rng.uniform(-0.3, 0.3, n), "alpha": rng.uniform(-0.2, 0.2, n),
          "gamma": rng.uniform(-0.05, 0.05, n), "Vx": rng.uniform(5, 35, n), "P": np.full(n, 2.2e5),
          "phit": np.zeros(n), "road_friction": rng.choice([0.35, 1.0], n)}
    assert set(op) == set(OPERATING_POINT)
    muFz = op["road_friction"] * op["Fz"]
    pac = np.stack([muFz * np.sin(1.6 * np.arctan(12 * op["kappa"])), -muFz * np.sin(1.4 * np.arctan(10 * op["alpha"])),
                    0.02 * muFz * np.sin(2 * np.arctan(8 * op["alpha"]))], 1)
    bru = pac * 0.9
    rel = np.stack([op["kappa"], op["alpha"]], 1) * 0.9
    ref = pac * [1.05, 0.93, 1.1] + rng.normal(0, 25, pac.shape)
    consts = TyreConstants(4000.0, 0.31, 2.2e5)
    arrays = Arrays(build_features(op, pac, bru, rel, consts), pac, force_scale(op["Fz"], op["road_friction"]), ref)
    val = Arrays(arrays.features[:50_000], pac[:50_000], arrays.S[:50_000], ref[:50_000])
    epochs = 3
    cfg = TrainConfig(seed=0, max_epochs=epochs, patience=100, batch_size=4096, learning_rate=3e-3, progress=False)
    result = fit(arrays, val, consts, cfg)
    per_epoch = result.seconds / epochs
    # floor: one forward+backward of a single 15x32 linear layer over the same data, same batch size
    x = torch.as_tensor(arrays.features[:, :], dtype=torch.float32)
    lin = torch.nn.Linear(x.shape[1], 32)
    t = time.perf_counter()
    for i in range(0, n, 4096):
        lin(x[i:i + 4096]).sum().backward()
    floor = time.perf_counter() - t
    print(f"training: {per_epoch:.1f} s per epoch over {n} samples (batch 4096, 1 process, 1 thread; "
          f"{epochs} epochs in {result.seconds:.1f} s); an early-stopped run of ~10 epochs = {10 * per_epoch:.0f} s; "
          f"goal <= 60 s for 1 M samples on 2 cores (use torchrun --nproc-per-node 2); "
          f"floor one-linear-layer pass {floor:.2f} s (epoch = {per_epoch / floor:.0f}x the floor)")


def bench_fuse() -> None:
    """The node's per-message learned fusion (numpy, one wheel) with the shipped checkpoint."""
    from tyre_node.core.profiles import node_physics
    from tyre_node.fusion.inference import load_fusion
    from tyre_node.physics.wheel import WheelInput, WheelState, step
    from tyre_node.resources import package_share

    model = node_physics(None)[0]  # the default profile's wheel model: the one the checkpoint was trained with
    fusion = load_fusion(package_share() / "config" / "fusion" / "default.safetensors", model)
    inp = WheelInput(Fz=4000.0, kappa=-0.03, alpha=0.04, gamma=0.0, Vx=20.0, P=2.2e5, phit=0.0, road_friction=0.8)
    out = step(model, WheelState(), inp, 0, fusion.fusion_model)
    calls = 5000
    per_call = _median_time(lambda: [fusion.fuse(inp, out.pacejka, out.brush, *out.fusion_slips)
                                       for _ in range(calls)], repeats=5) / calls
    floor = _median_time(lambda: [np.tanh(np.zeros(4)) for _ in range(calls)], repeats=5) / calls
    print(f"learned fuse (one wheel, numpy): {per_call * 1e6:.1f} us per call (median of 5 x {calls}); "
          f"floor one tiny numpy call {floor * 1e6:.2f} us ({per_call / floor:.0f}x)")


def main() -> None:
    bench_replay()
    bench_training()
    bench_fuse()


if __name__ == "__main__":
    main()
