"""Simulator runs written as real MCAP bags, with exactly the input topics a live recording holds.

`write_sim_bag(directory, "sine_with_dwell", road="wet", seed=3)` runs `tyre_node.sim.simulate`
offline (no DDS) and records, through the project's `Recorder`, per wheel
`<ns>/wheels/<w>/state` (sensor_msgs/JointState named record) and `<ns>/wheels/<w>/force/reference`
(geometry_msgs/WrenchStamped), both stamped with the sim time (plus `start_ns`), the same
stamp on the state and its reference, log time = stamp. It returns the recording folder.

The messages are packed by `tyre_node.cdr`'s packers (the simulator publisher's, held equal to rclpy's
serialization by test_node_cdr), so no rclpy is needed, and the padding bytes are zeros where rclpy's
serializer leaves them undefined.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from tyre_node import contract
from tyre_node.cdr import joint_state_packer, wrench_stamped_packer
from tyre_node.contract import STATE_TYPE, WRENCH_TYPE
from tyre_node.fusion.channels import WRENCH_CHANNELS

DEFAULT_NAMESPACE = "/vehicle"
# Sim time 0 mapped to a fixed, plausible epoch (2026-01-01T00:00:00Z) so stamps look like a recording.
DEFAULT_START_NS = 1_767_225_600_000_000_000


@dataclass(frozen=True)
class SimBagSpec:
    """One simulator bag: manoeuvre, duration (None: its default), seed, road, sample rate."""
    maneuver: str
    duration: float | None = None
    seed: int = 0
    road: str | None = None
    rate: float = 100.0
    params: tuple[tuple[str, float], ...] = ()   # manoeuvre parameter overrides

    def label(self) -> str:
        return f"{self.maneuver}/{self.road or 'default road'}/seed {self.seed}"


def write_sim_bag(directory: Path | str, maneuver: str, duration: float | None = None, seed: int = 0,
                  road: str | None = None, rate: float = 100.0, namespace: str = DEFAULT_NAMESPACE,
                  start_ns: int = DEFAULT_START_NS, plant: Any = None, compression: str = "zstd",
                  internal_rate: float = 1000.0, params: dict[str, float] | None = None,
                  unmodelled: dict[str, float] | None = None) -> Path:
    """Simulate one manoeuvre and record it as a bag folder inside `directory`; returns that folder.

    `internal_rate` is the simulator's integration rate (Hz); tests use 500 Hz for speed.
    `unmodelled` maps reference channels (Fx ... Mz) to the value published instead of the plant's,
    e.g. {"Mz": 0.0} or {"Mz": nan}: a simulator or rig that does not model or measure them."""
    from tyre_node.bag.recorder import Recorder, RecorderConfig, unused_path
    from tyre_node.sim.integrator import simulate

    result = simulate(maneuver, duration=duration, rate=rate, seed=seed, road_name=road, plant=plant,
                      internal_rate=internal_rate, params=params or None)
    ns = namespace.rstrip("/")
    n_samples, n_wheels = result.states.shape[:2]
    stamps = start_ns + np.round(result.t * 1e9).astype(np.int64)
    provenance = {"source": "tyre_node.fusion.simbags", "simulation": json.dumps(result.meta, default=str)}
    cfg = RecorderConfig(Path(directory), name="sim", compression=compression,
                         queue_size=2 * n_samples * n_wheels + 16)
    recorder = Recorder(cfg, provenance)
    topics = {}
    for w in result.wheels:
        topics[w] = (contract.state_topic(w, ns), contract.reference_topic(w, ns))
        recorder.add_topic(topics[w][0], STATE_TYPE)
        recorder.add_topic(topics[w][1], WRENCH_TYPE)
    recorder.start()
    pack_state = [joint_state_packer(result.channels, contract.frame_id(w)) for w in result.wheels]
    pack_reference = [wrench_stamped_packer(contract.frame_id(w)) for w in result.wheels]
    reference = np.array(result.reference, float)
    for name, value in (unmodelled or {}).items():
        reference[..., WRENCH_CHANNELS.index(name)] = value
    for k in range(n_samples):
        stamp = int(stamps[k])
        sec, nanosec = divmod(stamp, 1_000_000_000)
        for i, w in enumerate(result.wheels):
            recorder.write(topics[w][0], pack_state[i](sec, nanosec, result.states[k, i].tolist()), stamp)
            recorder.write(topics[w][1], pack_reference[i](sec, nanosec, reference[k, i].tolist()), stamp)
    status = recorder.close()
    if status.state == "error" or status.dropped:
        raise RuntimeError(f"recording the simulator bag failed: state {status.state}, "
                           f"dropped {status.dropped}, error {status.error}")
    folder = Path(status.path)  # named descriptively (its files are named relative to it)
    return folder.rename(unused_path(folder.with_name(f"{maneuver}_{road or 'default'}_s{seed}")))


def write_sim_bags(directory: Path | str, specs: Iterable[SimBagSpec], **kwargs: Any) -> list[Path]:
    """`write_sim_bag` for each spec, in order."""
    return [write_sim_bag(directory, s.maneuver, s.duration, s.seed, s.road, s.rate, params=dict(s.params), **kwargs)
            for s in specs]


# The shipped checkpoint's data (config/fusion/default.safetensors). Training covers dry (1.0),
# snow (0.35) and ice (0.15) roads; evaluation holds out both manoeuvres (sine with dwell, mu-split
# braking) and a friction level (wet, 0.7) that training never saw.
DEFAULT_TRAINING: tuple[SimBagSpec, ...] = (
    SimBagSpec("random", 60.0, seed=1, road="dry"),
    SimBagSpec("random", 60.0, seed=2, road="snow"),
    SimBagSpec("braking", seed=3, road="dry"),
    SimBagSpec("braking", seed=4, road="snow"),
    SimBagSpec("acceleration", seed=5, road="dry"),
    SimBagSpec("acceleration", seed=6, road="snow"),
    SimBagSpec("step_steer", seed=7, road="dry"),
    SimBagSpec("step_steer", seed=8, road="snow"),
    SimBagSpec("slalom", seed=9, road="dry"),
    SimBagSpec("braking", seed=11, road="ice"),
    SimBagSpec("acceleration", seed=12, road="ice"),
    SimBagSpec("random", 30.0, seed=13, road="ice"),
    # moderate, unlocked braking and traction: steady combined slip below the force peak
    SimBagSpec("braking", seed=14, road="dry", params=(("brake_torque", 3500.0),)),
    SimBagSpec("braking", seed=15, road="snow", params=(("brake_torque", 1500.0),)),
    SimBagSpec("acceleration", seed=16, road="dry", params=(("drive_torque", 1500.0),)),
)
DEFAULT_EVALUATION: tuple[SimBagSpec, ...] = (
    SimBagSpec("sine_with_dwell", seed=101, road="wet"),
    # a firm counter-steer keeps the car straight (the default gain lets it spin and roll backwards)
    SimBagSpec("mu_split_braking", seed=102, road="mu_split", params=(("countersteer_gain", 1.0),)),
    SimBagSpec("braking", seed=103, road="wet"),
)


def write_default_bags(directory: Path | str, progress: bool = True) -> tuple[list[Path], list[Path]]:
    """Write DEFAULT_TRAINING and DEFAULT_EVALUATION into directory/train and directory/eval."""
    from tqdm import tqdm

    def write(sub: str, specs: tuple[SimBagSpec, ...]) -> list[Path]:
        bar = tqdm(specs, desc=f"simulating {sub} bags", unit="bag", disable=not progress)
        return write_sim_bags(Path(directory) / sub, bar)

    return write("train", DEFAULT_TRAINING), write("eval", DEFAULT_EVALUATION)
