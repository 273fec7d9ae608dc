"""The physics guard, property-tested on random ensembles (numpy serving path and torch path): the
friction bound for any inputs; mirror equivariance (fused force odd in slip) exactly when the
asymmetric heads are zero (the symmetry is a prior, `network.py`), and not otherwise."""
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from tyre_node.fusion.checkpoint import Checkpoint
from tyre_node.fusion.features import FORCE_SCALE_FLOOR, build_features, force_scale
from tyre_node.fusion.inference import GAIN_LIMIT, LearnedFusion

from _fusion_helpers import CONSTANTS, net_from_tensors, random_tensors

HIDDEN = (16, 16)


def fusion_for(seed: int, weight_scale: float = 3.0, asymmetry: float = 1.0) -> LearnedFusion:
    # Large random weights: corrections of many times mu*Fz, so the friction bound really binds.
    t = random_tensors(seed, HIDDEN, weight_scale=weight_scale, asymmetry=asymmetry)
    return LearnedFusion(Checkpoint(None, {k: np.asarray(v, float) for k, v in t.items()}, HIDDEN, ""))


FUSIONS = [fusion_for(s) for s in range(3)]
SYMMETRIC = [fusion_for(s, asymmetry=0.0) for s in range(3)]

finite = dict(allow_nan=False, allow_infinity=False)
sample = st.fixed_dictionaries({
    "Fz": st.floats(0.0, 2.0e4, **finite), "kappa": st.floats(-1.5, 1.5, **finite),
    "alpha": st.floats(-1.2, 1.2, **finite), "gamma": st.floats(-0.2, 0.2, **finite),
    "Vx": st.floats(-40, 60, **finite), "P": st.floats(1e5, 4e5, **finite), "phit": st.floats(-0.5, 0.5, **finite),
    "road_friction": st.floats(0.0, 2.0, **finite),
    "pac": st.lists(st.floats(-3e4, 3e4, **finite), min_size=3, max_size=3),
    "bru": st.lists(st.floats(-3e4, 3e4, **finite), min_size=3, max_size=3),
    "relaxed": st.lists(st.floats(-1.2, 1.2, **finite), min_size=2, max_size=2),
})


def batch(samples):
    op = {k: np.array([s[k] for s in samples]) for k in ("Fz", "kappa", "alpha", "gamma", "Vx", "P", "phit",
                                                          "road_friction")}
    return (op, np.array([s["pac"] for s in samples]), np.array([s["bru"] for s in samples]),
            np.array([s["relaxed"] for s in samples]))


def mirrored(op, pac, bru, rel, flip_k: bool, flip_a: bool):
    op = dict(op)
    sk, sa = (-1.0 if flip_k else 1.0), (-1.0 if flip_a else 1.0)
    op["kappa"] = sk * op["kappa"]
    for key in ("alpha", "gamma", "phit"):
        op[key] = sa * op[key]
    out_signs = np.array([sk, sa, sa])
    return op, pac * out_signs, bru * out_signs, rel * [sk, sa], out_signs


@settings(max_examples=150, deadline=None)
@given(st.lists(sample, min_size=1, max_size=8), st.integers(0, len(FUSIONS) - 1))
def test_fused_force_is_odd_in_slip_without_asymmetric_heads(samples, which):
    fusion = SYMMETRIC[which]
    op, pac, bru, rel = batch(samples)
    fused = fusion.fuse_batch(op, pac, bru, rel)
    for flip_k, flip_a in ((True, False), (False, True), (True, True)):
        m_op, m_pac, m_bru, m_rel, signs = mirrored(op, pac, bru, rel, flip_k, flip_a)
        np.testing.assert_allclose(fusion.fuse_batch(m_op, m_pac, m_bru, m_rel), fused * signs,
                                   rtol=1e-12, atol=1e-9)


@settings(max_examples=150, deadline=None)
@given(st.lists(sample, min_size=1, max_size=8), st.integers(0, 2 * len(FUSIONS) - 1))
def test_fused_force_stays_inside_the_friction_bound(samples, which):
    fusion = (FUSIONS + SYMMETRIC)[which]
    op, pac, bru, rel = batch(samples)
    fused = fusion.fuse_batch(op, pac, bru, rel)
    S = force_scale(op["Fz"], op["road_friction"])
    assert np.all(np.isfinite(fused))
    assert np.all(np.hypot(fused[:, 0], fused[:, 1]) <= fusion.force_bound * S * (1 + 1e-12))
    assert np.all(np.abs(fused[:, 2]) <= fusion.moment_bound * S * CONSTANTS.R0 * (1 + 1e-12))


def test_asymmetric_heads_give_an_offset_at_zero_slip():
    """What the symmetric model cannot do: a non-zero correction with every slip and every odd model
    output zero (an offset: conicity, ply steer, rolling resistance, residual aligning torque)."""
    op = {"Fz": np.array([4000.0]), "kappa": np.array([0.0]), "alpha": np.array([0.0]), "gamma": np.array([0.0]),
          "Vx": np.array([20.0]), "P": np.array([2.2e5]), "phit": np.array([0.0]), "road_friction": np.array([1.0])}
    zero = np.zeros((1, 3))
    for symmetric, asymmetric in zip(SYMMETRIC, FUSIONS, strict=True):
        np.testing.assert_allclose(symmetric.fuse_batch(op, zero, zero, np.zeros((1, 2))), 0.0, atol=1e-9)
        assert np.min(np.abs(asymmetric.fuse_batch(op, zero, zero, np.zeros((1, 2))))) > 1.0


def test_guard_binds_for_large_corrections_and_keeps_the_direction():
    fusion = FUSIONS[0]
    op = {"Fz": np.array([4000.0]), "kappa": np.array([0.0]), "alpha": np.array([0.0]), "gamma": np.array([0.0]),
          "Vx": np.array([20.0]), "P": np.array([2.2e5]), "phit": np.array([0.0]), "road_friction": np.array([1.0])}
    pac = np.array([[30000.0, 40000.0, 0.0]])  # far outside any friction circle
    fused = fusion.fuse_batch(op, pac, pac, np.zeros((1, 2)))
    d = fusion.correction(build_features(op, pac, pac, np.zeros((1, 2)), CONSTANTS))[0]   # (K, 6)
    gain = 1.0 + GAIN_LIMIT * np.tanh(d[:, 3:5] / GAIN_LIMIT)
    raw = (pac[0, :2] * gain + 4000.0 * d[:, :2]).mean(axis=0)   # the members' mean, before the guard
    assert np.hypot(*fused[0, :2]) == pytest.approx(fusion.force_bound * 4000.0, rel=1e-12)
    np.testing.assert_allclose(fused[0, :2] / np.hypot(*fused[0, :2]), raw / np.hypot(*raw), rtol=1e-12)


def test_zero_road_friction_gives_almost_no_force():
    fusion = FUSIONS[1]
    op = {"Fz": np.array([4000.0]), "kappa": np.array([0.1]), "alpha": np.array([0.1]), "gamma": np.array([0.0]),
          "Vx": np.array([20.0]), "P": np.array([2.2e5]), "phit": np.array([0.0]), "road_friction": np.array([0.0])}
    fused = fusion.fuse_batch(op, np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 2)))
    assert np.all(np.abs(fused) <= fusion.force_bound * FORCE_SCALE_FLOOR)


@settings(max_examples=40, deadline=None)
@given(st.lists(sample, min_size=1, max_size=6))
def test_torch_training_path_obeys_the_same_guard(samples):
    tensors = random_tensors(7, HIDDEN, weight_scale=3.0, asymmetry=0.0)
    net = net_from_tensors(tensors, HIDDEN, torch.float64)
    op, pac, bru, rel = batch(samples)
    x = torch.as_tensor(build_features(op, pac, bru, rel, CONSTANTS))
    S = torch.as_tensor(force_scale(op["Fz"], op["road_friction"]))
    with torch.no_grad():
        fused = net(x, torch.as_tensor(pac), S).numpy()
        for flip_k, flip_a in ((True, False), (False, True)):
            m_op, m_pac, m_bru, m_rel, signs = mirrored(op, pac, bru, rel, flip_k, flip_a)
            xm = torch.as_tensor(build_features(m_op, m_pac, m_bru, m_rel, CONSTANTS))
            np.testing.assert_allclose(net(xm, torch.as_tensor(m_pac), S).numpy(), fused * signs,
                                       rtol=1e-12, atol=1e-9)
    assert np.all(np.hypot(fused[:, 0], fused[:, 1]) <= float(net.force_bound) * S.numpy() * (1 + 1e-12))


def test_gain_on_the_magic_formula_is_bounded():
    from tyre_node.fusion import network

    assert network.GAIN_LIMIT == GAIN_LIMIT
    fusion = FUSIONS[2]
    rng = np.random.default_rng(0)
    x = rng.normal(0, 50, (100, len(fusion._center)))
    raw_gain = fusion.correction(x)[..., 3:]
    gain = 1.0 + GAIN_LIMIT * np.tanh(raw_gain / GAIN_LIMIT)
    assert np.all((gain >= 1 - GAIN_LIMIT) & (gain <= 1 + GAIN_LIMIT))  # equality only by tanh rounding to 1
