"""Bags -> paired samples: stamp order, transient state carried, unpaired and bad states counted."""
import math

import numpy as np
import pytest

pytest.importorskip("sensor_msgs.msg")
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState

from tyre_node.bag.recorder import Recorder, RecorderConfig
from tyre_node.fusion.dataset import StateRules, bag_sha256, load_bag, replay_stream
from tyre_node.physics.state import DROP_REASONS, ChannelDefaults, InputLimits, parse_state
from tyre_node.physics.wheel import WheelInput, WheelModel, replay
from tyre_node.resources import default_tir_path

NS = "/car"
T0 = 1_700_000_000_000_000_000
DT = 10_000_000  # 100 Hz


@pytest.fixture(scope="module")
def model():
    return WheelModel.from_tir(default_tir_path())


def state(stamp, kappa, alpha, fz=4000.0, extra=None):
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
    names = ["slip_ratio", "slip_angle", "vertical_load", "longitudinal_speed"]
    values = [kappa, alpha, fz, 20.0]
    for k, v in (extra or {}).items():
        names.append(k)
        values.append(v)
    m.name, m.position = names, values
    return m


def reference(stamp, fx):
    m = WrenchStamped()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
    m.wrench.force.x = fx
    return m


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    rec = Recorder(RecorderConfig(tmp_path_factory.mktemp("bags")), {"test": "dataset"})
    topic_s, topic_r = f"{NS}/wheels/fl/state", f"{NS}/wheels/fl/force/reference"
    rec.add_topic(topic_s, "sensor_msgs/msg/JointState")
    rec.add_topic(topic_r, "geometry_msgs/msg/WrenchStamped")
    rec.add_topic(f"{NS}/wheels/rr/force/reference", "geometry_msgs/msg/WrenchStamped")
    rec.start()
    n = 40
    order = list(range(n))
    order[10], order[11] = order[11], order[10]  # two states logged out of stamp order
    for i in order:
        stamp = T0 + i * DT
        alpha = 0.08 if i >= 5 else 0.0  # a step steer: the relaxed slip lags behind
        rec.write(topic_s, state(stamp, 0.01, alpha), T0 + len(order) * 0 + i * DT)
        if i % 4 != 3:  # every 4th state has no reference
            rec.write(topic_r, reference(stamp, 100.0 + i), stamp)
    rec.write(topic_s, state(T0 + 99 * DT, float("nan"), 0.0), T0 + 99 * DT)        # invalid: NaN
    rec.write(topic_s, state(T0 + 98 * DT, 0.0, 0.0, fz=-10.0), T0 + 98 * DT)      # invalid: negative load
    bad = state(T0 + 97 * DT, 0.0, 0.0)
    bad.position = bad.position[:2]
    rec.write(topic_s, bad, T0 + 97 * DT)                                            # invalid: length mismatch
    rec.write(topic_r, reference(T0 + 500 * DT, 1.0), T0 + 500 * DT)                 # orphan: no state
    rec.write(f"{NS}/wheels/rr/force/reference", reference(T0, 1.0), T0)            # orphan stream
    status = rec.close()
    assert status.dropped == 0
    return status.path


def test_pairing_and_counts(bag, model):
    samples, stats = load_bag(bag, model, StateRules(), keep_unknown_friction=True)
    assert stats.states == 43 and stats.no_road_friction == 0
    assert dict(stats.invalid) == {"non_finite": 1, "negative_load": 1, "length_mismatch": 1}
    assert stats.paired == 30 and stats.skipped_no_reference == 10
    assert stats.orphan_references == 2 and stats.streams == 1
    assert len(samples) == 30
    assert np.all(np.diff(samples.stamp_ns) > 0)
    i = (samples.stamp_ns - T0) // DT
    assert np.all(i % 4 != 3)
    np.testing.assert_array_equal(samples.reference[:, 0], 100.0 + i)


def test_states_without_road_friction_are_replayed_but_not_paired(bag, model, tmp_path):
    """The trainer's default: a state without the road_friction channel is counted, not trained on
    (its features would be relative to the default friction), but it still carries the transient."""
    samples, stats = load_bag(bag, model, StateRules())
    assert samples is None and stats.paired == 0 and stats.no_road_friction == 30
    assert stats.skipped_no_reference == 10 and stats.as_dict()["no_road_friction"] == 30
    rec = Recorder(RecorderConfig(tmp_path), {"test": "dataset-friction"})
    topic_s, topic_r = f"{NS}/wheels/fl/state", f"{NS}/wheels/fl/force/reference"
    rec.add_topic(topic_s, "sensor_msgs/msg/JointState")
    rec.add_topic(topic_r, "geometry_msgs/msg/WrenchStamped")
    rec.start()
    for i in range(20):  # the channel only on the odd states; the step steer at i = 5
        stamp = T0 + i * DT
        rec.write(topic_s, state(stamp, 0.0, 0.08 if i >= 5 else 0.0, extra={"road_friction": 0.9} if i % 2 else None),
                  stamp)
        rec.write(topic_r, reference(stamp, 100.0 + i), stamp)
    path = rec.close().path
    samples, stats = load_bag(path, model, StateRules())
    assert stats.paired == 10 and stats.no_road_friction == 10
    assert np.all((samples.stamp_ns - T0) // DT % 2 == 1) and np.all(samples.op["road_friction"] == 0.9)
    kept, _ = load_bag(path, model, StateRules(), keep_unknown_friction=True)
    # the dropped states were replayed: the relaxed slips of the kept ones are those of the full series
    np.testing.assert_array_equal(kept.relaxed[1::2], samples.relaxed)


def test_replay_is_the_wheel_evaluator_on_every_state_in_stamp_order(bag, model):
    samples, _ = load_bag(bag, model, StateRules(ChannelDefaults(pressure=2.2e5)), keep_unknown_friction=True)
    stamps = T0 + np.arange(40) * DT
    alpha = np.where(np.arange(40) >= 5, 0.08, 0.0)
    inputs = {"Fz": np.full(40, 4000.0), "kappa": np.full(40, 0.01), "alpha": alpha, "gamma": np.zeros(40),
              "Vx": np.full(40, 20.0), "P": np.full(40, 2.2e5), "phit": np.zeros(40), "road_friction": np.ones(40)}
    expected = replay(model, inputs, stamps)
    keep = np.arange(40) % 4 != 3
    np.testing.assert_allclose(samples.pacejka, expected.pacejka[keep], rtol=1e-12)
    np.testing.assert_allclose(samples.brush, expected.brush[keep], rtol=1e-12)
    np.testing.assert_allclose(samples.relaxed[:, 1], expected.alpha_relaxed[keep], rtol=1e-12)
    # the transient state was carried through the states that have no reference
    lagging = samples.relaxed[(samples.stamp_ns - T0) // DT == 6, 1][0]
    assert 0.0 < lagging < 0.08


def test_defaults_fill_absent_channels(model):
    stamps_rows = [(T0 + i * DT, WheelInput(3000.0, 0.0, 0.02, 0.0, 15.0, 2.0e5, 0.0, 0.5 + 0.1 * i, None))
                   for i in (2, 0, 1)]
    stamps, cols, _, out = replay_stream(model, stamps_rows)
    assert list(stamps) == [T0, T0 + DT, T0 + 2 * DT]
    np.testing.assert_array_equal(cols["road_friction"], [0.5, 0.6, 0.7])
    assert np.isnan(cols["omega"]).all()
    assert out.pacejka.shape == (3, 6)


def test_bag_hash_is_stable(bag):
    a, b = bag_sha256(bag), bag_sha256(bag)
    assert a == b and len(a["sha256"]) == 64 and a["files"]


# One faulty state per node drop reason the physics layer decides (malformed_cdr is the bag reader's,
# non_finite_output the models'); the dataset must count each under exactly the node's reason.
FAULTS = {
    "length_mismatch": (["slip_ratio", "slip_angle", "vertical_load"], [0.0, 0.0]),
    "duplicate_channel": (["slip_ratio", "slip_ratio", "slip_angle", "vertical_load"], [0.0, 0.0, 0.0, 4e3]),
    "missing_channel": (["slip_ratio", "vertical_load"], [0.0, 4e3]),
    "non_finite": (["slip_ratio", "slip_angle", "vertical_load", "angular_speed"], [0.0, 0.0, 4e3, math.inf]),
    "negative_load": (["slip_ratio", "slip_angle", "vertical_load"], [0.0, 0.0, -1.0]),
    "absurd_load": (["slip_ratio", "slip_angle", "vertical_load"], [0.0, 0.0, 6.0e3]),  # profile limit 5 kN
    "absurd_slip": (["slip_ratio", "slip_angle", "vertical_load"], [0.0, 1.6, 4e3]),
    "absurd_speed": (["slip_ratio", "slip_angle", "vertical_load", "longitudinal_speed"], [0.0, 0.0, 4e3, 151.0]),
    "absurd_value": (["slip_ratio", "slip_angle", "vertical_load", "road_friction"], [0.0, 0.0, 4e3, 5e-4]),
}


def _joint_state(stamp, names, values):
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
    m.name, m.position = list(names), list(values)
    return m


@pytest.fixture(scope="module")
def faulty_bag(tmp_path_factory):
    rec = Recorder(RecorderConfig(tmp_path_factory.mktemp("faulty")), {"test": "dataset-faults"})
    topic_s, topic_r = f"{NS}/wheels/fl/state", f"{NS}/wheels/fl/force/reference"
    rec.add_topic(topic_s, "sensor_msgs/msg/JointState")
    rec.add_topic(topic_r, "geometry_msgs/msg/WrenchStamped")
    rec.start()
    stamp = T0
    for names, values in [*FAULTS.values(), (["slip_ratio", "slip_angle", "vertical_load"], [0.01, 0.0, 4.5e3])]:
        rec.write(topic_s, _joint_state(stamp, names, values), stamp)
        rec.write(topic_r, reference(stamp, 1.0), stamp)
        stamp += DT
    status = rec.close()
    return status.path


def test_fault_table_is_what_the_node_rejects():
    limits = InputLimits(max_vertical_load=5.0e3)
    for reason, (names, values) in FAULTS.items():
        assert reason in DROP_REASONS
        assert parse_state(names, values, ChannelDefaults(), limits).reason == reason


def test_drops_use_the_node_reasons_and_the_profile_limits(faulty_bag, model, tmp_path):
    from tyre_node.core.profiles import node_physics

    profile = tmp_path / "profile.yaml"
    profile.write_text("/**:\n  ros__parameters:\n    bad_input:\n      max_vertical_load: 5000.0\n"
                       "    defaults:\n      road_friction: 0.5\n      turn_slip: 0.01\n")
    node_model, rules, _tyre, _path = node_physics(profile)
    assert rules.limits.max_vertical_load == 5000.0
    assert (rules.defaults.road_friction, rules.defaults.turn_slip) == (0.5, 0.01)
    samples, stats = load_bag(faulty_bag, node_model, rules, keep_unknown_friction=True)
    assert dict(stats.invalid) == {reason: 1 for reason in FAULTS}
    assert stats.paired == 1 and len(samples) == 1
    # the accepted state took the profile's defaults for its absent channels
    assert samples.op["road_friction"][0] == 0.5 and samples.op["phit"][0] == 0.01
    # with the built-in limits the 6 kN state is a tyre state again
    _, stats = load_bag(faulty_bag, model, StateRules(), keep_unknown_friction=True)
    assert "absurd_load" not in stats.invalid and stats.paired == 2
