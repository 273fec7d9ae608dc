"""Runtime model switching under load, against a real node process over loopback DDS.

Two wheels receive states at 500 Hz each (1 kHz of states in all) while 20 valid parameter changes (fusion methods,
tyres, use_mode, explicit brush values, several parameters at once) and a few invalid ones are
made. Checks: no lost, duplicated or NaN outputs; every output triple (pacejka, brush, fused)
equals exactly what one whole model configuration computes for that input — never a mixture —
and the configurations follow the switch order; invalid changes are refused with a reason and
the old model keeps serving; diagnostics count the switches.
"""
from __future__ import annotations

import math
import os
import threading
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS must never leave loopback

import numpy as np
import pytest

from tyre_node.physics import blends, wheel
from tyre_node.physics.brush import BrushParams
from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.tir import read_tir
from tyre_node.resources import package_share

WHEELS = ("fl", "fr")
MODELS = ("pacejka", "brush", "fused")
TYRES = package_share() / "config" / "tyres"
BOOK = str(TYRES / "PacejkaBook_Defaults.tir")
MF61 = str(TYRES / "MagicFormula61_Paramerters.tir")
MF52 = str(TYRES / "MagicFormula52_Paramerters.tir")
RATE_HZ = 500.0  # per wheel
PER_PHASE = 150  # states per wheel between two switches (0.3 s at RATE_HZ)

BASE = {"pacejka.tir_file": BOOK, "pacejka.use_mode": 111, "brush.mode": "derived",
        "brush.cpx": 0.0, "brush.cpy": 0.0, "brush.a": 0.0, "brush.mu_x": 0.0, "brush.mu_y": 0.0,
        "fusion.method": "linear", "fusion.linear.w": 0.5, "fusion.sigmoid.s": 10.0,
        "fusion.sigmoid.c": 0.5}
SWITCHES = [
    {"fusion.method": "sigmoid"},
    {"pacejka.tir_file": MF61},
    {"fusion.method": "pacejka"},
    {"fusion.method": "brush"},
    {"pacejka.tir_file": BOOK, "fusion.method": "linear", "fusion.linear.w": 0.8},
    {"pacejka.use_mode": 211},
    {"brush.mode": "explicit", "brush.cpx": 4.0e6, "brush.cpy": 2.5e6, "brush.a": 0.07,
     "brush.mu_x": 1.1, "brush.mu_y": 0.95},
    {"fusion.method": "sigmoid", "fusion.sigmoid.s": 0.002, "fusion.sigmoid.c": -100.0},
    {"brush.mode": "derived"},
    {"pacejka.tir_file": MF52, "pacejka.use_mode": 111},
    {"fusion.method": "pacejka"},
    {"fusion.method": "linear", "fusion.linear.w": 0.2},
    {"pacejka.tir_file": MF61},
    {"brush.cpx": 3.0e6},  # an explicit value set while in derived mode: accepted, no model change
    {"brush.mode": "explicit"},
    {"fusion.method": "brush"},
    {"pacejka.tir_file": BOOK},
    {"pacejka.use_mode": 111, "brush.mode": "derived"},
    {"fusion.method": "sigmoid"},
    {"fusion.method": "linear", "fusion.linear.w": 0.5},
]
INVALID = [
    ({"pacejka.tir_file": "/nonexistent/tyre.tir"}, "pacejka.tir_file"),
    ({"fusion.method": "learned", "fusion.checkpoint": ""}, "learned"),
    ({"fusion.method": "learned", "fusion.checkpoint": "/nonexistent/x.safetensors"},
     "fusion.checkpoint"),
    ({"fusion.method": "bogus"}, "fusion.method"),
    ({"pacejka.use_mode": 131}, "use_mode"),
    ({"brush.mode": "explicit", "brush.cpx": 0.0}, "brush"),
]


def configurations() -> list[dict]:
    configs = [dict(BASE)]
    for change in SWITCHES:
        configs.append({**configs[-1], **change})
    return configs


def evaluator(cfg: dict):
    """One whole model configuration evaluated with the physics layer directly."""
    tp = read_tir(cfg["pacejka.tir_file"])
    mf = MagicFormula(tp, use_mode=cfg["pacejka.use_mode"])
    if cfg["brush.mode"] == "explicit":
        r = mf.evaluate_point(tp["FNOMIN"], 0.0, 0.0, 0.0, 0.0, tp["LONGVL"], tp["INFLPRES"])
        brush = BrushParams(math.copysign(cfg["brush.cpx"], r.Kxk),
                            math.copysign(cfg["brush.cpy"], r.Kya), cfg["brush.a"],
                            cfg["brush.mu_x"], cfg["brush.mu_y"])
    else:
        brush = "derived"
    model = wheel.WheelModel(mf, brush=brush, pacejka_transient=False, max_gap_s=0.1,
                             relaxation=cfg.get("transient.relaxation", "nonlinear"))  # the default profile's
    method = cfg["fusion.method"]

    def evaluate(ch: dict) -> tuple:
        inp = wheel.WheelInput(Fz=ch["vertical_load"], kappa=ch["slip_ratio"],
                               alpha=ch["slip_angle"], gamma=0.0, Vx=ch["longitudinal_speed"],
                               P=ch["pressure"])
        out = wheel.step(model, wheel.WheelState(), inp, 0)
        p, b = np.asarray(out.pacejka), np.asarray(out.brush)
        if method == "linear":
            f = blends.linear_blend(p, b, cfg["fusion.linear.w"])
        elif method == "sigmoid":
            f = blends.sigmoid_blend(p, b, cfg["fusion.sigmoid.s"], cfg["fusion.sigmoid.c"])
        else:
            f = p if method == "pacejka" else b
        return (out.pacejka, out.brush, tuple(np.asarray(f, dtype=float).tolist()))
    return evaluate


def operating_points(n: int = 40) -> list[dict]:
    rng = np.random.default_rng(3)
    return [{"slip_ratio": float(rng.uniform(-0.25, 0.25)), "slip_angle": float(rng.uniform(-0.15, 0.15)),
             "vertical_load": float(rng.uniform(2000.0, 6000.0)),
             "longitudinal_speed": float(rng.uniform(10.0, 30.0)),
             "pressure": float(rng.uniform(2.0e5, 2.6e5))} for _ in range(n)]


@pytest.fixture(scope="module")
def node():
    from testing.harness import ForceClient, NodeProcess
    # starts in BASE: linear, not the default profile's learned fusion (its .tir is the default)
    with NodeProcess(["-p", "wheels:=[fl, fr]", "-p", "qos.depth:=10000",
                      "-p", "fusion.method:=linear", "-p", "diagnostics.period:=0.5"]) as proc:
        client = ForceClient(WHEELS, depth=10000)
        try:
            client.wait_for_node(proc=proc)
            yield proc, client
        finally:
            client.close()


@pytest.mark.timeout(120)
def test_switching_under_load(node):
    from testing.harness import diagnostics_values
    proc, client = node
    configs = configurations()
    points = operating_points()
    expected = [[ev(p) for p in points] for ev in map(evaluator, configs)]
    done_switches = [0]
    progress = [0]  # states published per wheel so far
    published: dict[str, list[tuple[int, int, int]]] = {w: [] for w in WHEELS}  # stamp, point, lo
    total = (len(SWITCHES) + 1) * PER_PHASE

    def publisher() -> None:
        period = 1.0 / RATE_HZ
        next_t = time.perf_counter()
        for k in range(total):
            # never more than one phase ahead of the switching, so a slow (loaded) machine cannot
            # pile up more states than the queues hold
            while k >= (done_switches[0] + 2) * PER_PHASE:
                time.sleep(0.001)
                next_t = time.perf_counter()
            lo = done_switches[0]
            for w in WHEELS:
                stamp = (k + 1) * 10**9  # 1 s apart: each state is evaluated steady, on its own
                client.publish_state(w, points[k % len(points)], stamp)
                published[w].append((stamp, k % len(points), lo))
            progress[0] = k + 1
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)

    thread = threading.Thread(target=publisher, daemon=True)
    thread.start()
    try:
        for i, change in enumerate(SWITCHES):
            while progress[0] < (i + 1) * PER_PHASE - PER_PHASE // 2:  # switch while states flow
                time.sleep(0.002)
            if i % 4 == 1:  # an invalid change now and then: refused, old model keeps serving
                bad, word = INVALID[(i // 4) % len(INVALID)]
                results = client.set_parameters(bad)
                assert not all(r.successful for r in results), bad
                assert any(word in r.reason for r in results), [r.reason for r in results]
            results = client.set_parameters(change)
            assert all(r.successful for r in results), [r.reason for r in results]
            done_switches[0] = i + 1
    finally:
        thread.join(timeout=120)
    n_sent = {w: len(published[w]) for w in WHEELS}
    client.wait_until(lambda: all(client.count(w, m) >= n_sent[w] for w in WHEELS for m in MODELS),
                      60, proc, f"all outputs of {n_sent} states")
    time.sleep(0.3)  # anything extra (a duplicate) would arrive now
    received = client.snapshot()
    for w in WHEELS:
        by_model = {}
        for m in MODELS:
            got = received[(w, m)]
            stamps = [r.stamp_ns for r in got]
            assert stamps == [s for s, _, _ in published[w]], f"{w}/{m}: lost, duplicated or reordered"
            assert all(all(math.isfinite(x) for x in r.values) for r in got)
            by_model[m] = got
        j = 0
        seen = set()
        for i, (_stamp, point, lo) in enumerate(published[w]):
            triple = tuple(by_model[m][i].values for m in MODELS)
            matches = [c for c in range(len(configs)) if expected[c][point] == triple]
            assert matches, f"{w} state {i}: the outputs match no single model configuration"
            feasible = [c for c in matches if c >= max(j, lo)]
            assert feasible, (f"{w} state {i}: from configuration {matches}, but configuration "
                              f">= {max(j, lo)} was already active")
            j = feasible[0]
            seen.add(j)
        assert j == len(configs) - 1, "the last switch never took effect"
        assert len(seen) >= 15, f"only configurations {sorted(seen)} were observed"
    diag = diagnostics_values(client.latest_diagnostics(after_ns=time.time_ns(), timeout=3.0))
    node_status = diag["/tyre_node: node"]
    assert int(node_status["model_switches"]) == len(SWITCHES) - 1  # one change is a no-op
    assert node_status["fusion_method"] == "linear"
    assert proc.alive()
