"""The topic contract, against a real node process over loopback DDS: three outputs per valid
state per wheel, stamps copied, frame ids, values exactly equal to the physics layer's for the
same inputs (transient state carried message to message), ISO-W signs."""
from __future__ import annotations

import math
import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS must never leave loopback

import numpy as np
import pytest

from tyre_node.physics import blends, wheel
from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.tir import read_tir
from tyre_node.resources import package_share

WHEELS = ("fl", "fr", "rl", "rr")
MODELS = ("pacejka", "brush", "fused")
NS = "/vehicle"
TIR = package_share() / "config" / "tyres" / "PacejkaBook_Defaults.tir"
N_STATES = 60
DT_NS = 1_000_000  # 1 ms: shorter than transient.max_gap, so the brush slip state carries over


@pytest.fixture(scope="module")
def node():
    from testing.harness import ForceClient, NodeProcess
    with NodeProcess(["-r", f"__ns:={NS}", "-p", f"pacejka.tir_file:={TIR}",
                      "-p", "fusion.method:=linear", "-p", "fusion.linear.w:=0.3",
                      "-p", "qos.depth:=1000"]) as proc:
        client = ForceClient(WHEELS, namespace=NS)
        try:
            client.wait_for_node(proc=proc)
            yield proc, client
        finally:
            client.close()


def physics_model() -> wheel.WheelModel:
    return wheel.WheelModel(MagicFormula(read_tir(TIR), use_mode=111), brush="derived",
                            pacejka_transient=False, max_gap_s=0.1, relaxation="nonlinear")  # the default profile's


def random_states(rng: np.random.Generator, n: int) -> list[dict[str, float]]:
    """Operating points with a varying subset of optional channels, in shuffled order."""
    states = []
    for _ in range(n):
        ch = {"slip_ratio": rng.uniform(-0.3, 0.3), "slip_angle": rng.uniform(-0.2, 0.2),
              "vertical_load": rng.uniform(1000.0, 7000.0)}
        if rng.random() < 0.5:
            ch["inclination_angle"] = rng.uniform(-0.05, 0.05)
        if rng.random() < 0.5:
            ch["longitudinal_speed"] = rng.uniform(5.0, 40.0)
        if rng.random() < 0.5:
            ch["pressure"] = rng.uniform(1.8e5, 2.6e5)
        if rng.random() < 0.3:
            ch["road_friction"] = rng.uniform(0.5, 1.0)
        keys = list(ch)
        rng.shuffle(keys)
        states.append({k: float(ch[k]) for k in keys})
    return states


def expected_outputs(model, states, stamps, w=0.3):
    state = wheel.WheelState()
    out = []
    for ch, stamp in zip(states, stamps, strict=True):
        inp = wheel.WheelInput(
            Fz=ch["vertical_load"], kappa=ch["slip_ratio"], alpha=ch["slip_angle"],
            gamma=ch.get("inclination_angle", 0.0), Vx=ch.get("longitudinal_speed"),
            P=ch.get("pressure"), phit=ch.get("turn_slip", 0.0),
            road_friction=ch.get("road_friction", 1.0), omega=ch.get("angular_speed"))
        r = wheel.step(model, state, inp, stamp)
        fused = tuple(blends.linear_blend(np.asarray(r.pacejka), np.asarray(r.brush), w).tolist())
        out.append({"pacejka": r.pacejka, "brush": r.brush, "fused": fused})
    return out


@pytest.mark.timeout(90)
def test_three_outputs_per_state_exact_values(node):
    proc, client = node
    client.clear()
    rng = np.random.default_rng(7)
    sent = {}
    for i, w in enumerate(WHEELS):
        states = random_states(rng, N_STATES)
        stamps = [1_700_000_000_000_000_000 + i * 10**12 + k * DT_NS for k in range(N_STATES)]
        sent[w] = (states, stamps)
    for k in range(N_STATES):  # interleave the wheels, like a simulator step does
        for w in WHEELS:
            states, stamps = sent[w]
            client.publish_state(w, states[k], stamps[k])
    client.wait_until(lambda: all(client.count(w, m) >= N_STATES for w in WHEELS for m in MODELS),
                      30, proc, "all outputs")
    received = client.snapshot()
    model = physics_model()
    for w in WHEELS:
        states, stamps = sent[w]
        expected = expected_outputs(model, states, stamps)
        for m in MODELS:
            got = received[(w, m)]
            assert len(got) == N_STATES, (w, m, len(got))  # none lost, none duplicated
            assert [r.stamp_ns for r in got] == stamps        # stamps copied, order kept
            assert {r.frame_id for r in got} == {f"wheel_{w}"}
            for k, r in enumerate(got):
                assert r.values == tuple(expected[k][m]), (w, m, k)  # exact, not approximate


@pytest.mark.timeout(60)
def test_iso_w_signs(node):
    """ISO-W: drive slip > 0 gives Fx > 0; slip angle > 0 gives Fy < 0 and a positive aligning
    moment; Fz is the (positive) load. Stamps 1 s apart: steady state for each."""
    proc, client = node
    client.clear()
    base = 1_800_000_000_000_000_000
    cases = [{"slip_ratio": 0.1, "slip_angle": 0.0, "vertical_load": 4000.0},
             {"slip_ratio": -0.1, "slip_angle": 0.0, "vertical_load": 4000.0},
             {"slip_ratio": 0.0, "slip_angle": 0.05, "vertical_load": 4000.0},
             {"slip_ratio": 0.0, "slip_angle": -0.05, "vertical_load": 4000.0}]
    for k, ch in enumerate(cases):
        client.publish_state("fl", ch, base + k * 10**9)
    client.wait_until(lambda: all(client.count("fl", m) >= len(cases) for m in MODELS), 10, proc)
    got = client.snapshot()
    for m in ("pacejka", "brush"):
        drive, brake, left, right = (r.values for r in got[("fl", m)])
        assert drive[0] > 100.0 and brake[0] < -100.0, m
        assert left[1] < -100.0 and right[1] > 100.0, m
        assert left[5] > 0.0 and right[5] < 0.0, m
        assert all(math.isclose(v[2], 4000.0, rel_tol=0.05) for v in (drive, brake, left, right))


def test_help_topic_table_names_every_output():
    # `tyre node --help` is built from contract.TOPICS; force/fused_std was missing from it
    from tyre_node import contract

    table = contract.topic_table()
    for output in contract.OUTPUTS:
        assert output in table, output
