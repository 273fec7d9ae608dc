"""The fused standard deviation (issue 16 item 6): the calibration recovers a known noise model, the
coverage of a calibrated Gaussian is 95.4 %, and the served std (numpy, one pass of the folded
ensemble) equals an independent torch computation from the members' forces."""
import math

import numpy as np
import torch

from tyre_node.fusion.checkpoint import Checkpoint
from tyre_node.fusion.features import build_features, force_scale
from tyre_node.fusion.inference import LearnedFusion
from tyre_node.fusion.uncertainty import calibrated_std, coverage, fit_calibration

from _fusion_helpers import (
    CONSTANTS,
    net_from_tensors,
    random_model_outputs,
    random_operating_points,
    random_relaxed,
    random_tensors,
)

torch.set_num_threads(1)
HIDDEN = (16, 16)


def test_calibration_recovers_a_known_spread_scale_and_floor():
    rng = np.random.default_rng(0)
    n = 40_000
    variance = np.column_stack([rng.gamma(1.0, 400.0, n), np.zeros(n)])   # second channel: no spread
    true = np.array([[3.0, 20.0], [0.0, 7.0]])
    residual = rng.standard_normal((n, 2)) * calibrated_std(variance, true)
    fitted = fit_calibration(variance, residual)
    np.testing.assert_allclose(fitted[0], true[0], rtol=0.05)
    assert fitted[1, 0] == 0.0 and math.isclose(fitted[1, 1], 7.0, rel_tol=0.03)
    inside = coverage(residual, calibrated_std(variance, fitted))
    np.testing.assert_allclose(inside, math.erf(2 / math.sqrt(2)), atol=0.005)   # 95.45 %


def test_heavy_tails_get_the_conformal_level_not_the_rms():
    """Residuals with bursts (a transient): +-2 RMS would hold ~99 %; the conformal level holds 95.45 %."""
    rng = np.random.default_rng(3)
    n = 20_000
    burst = rng.random((n, 1)) < 0.03                                    # 3 % of samples in transients
    residual = rng.standard_normal((n, 1)) * np.where(burst, 150.0, 10.0)
    variance = np.zeros((n, 1))
    fitted = fit_calibration(variance, residual)
    rms = float(np.sqrt(np.mean(residual ** 2)))
    assert np.mean(np.abs(residual) <= 2 * rms) > 0.975
    np.testing.assert_allclose(coverage(residual, calibrated_std(variance, fitted)), 0.9545, atol=0.002)


def test_nan_residuals_are_left_out():
    rng = np.random.default_rng(1)
    variance = rng.gamma(1.0, 100.0, (5000, 1))
    residual = rng.standard_normal((5000, 1)) * np.sqrt(4.0 * variance + 25.0)
    with_nan = residual.copy()
    with_nan[::7] = np.nan
    np.testing.assert_allclose(fit_calibration(variance, with_nan), fit_calibration(variance[~np.isnan(with_nan[:, 0])],
                                                                                   residual[~np.isnan(with_nan[:, 0])]))
    assert np.isnan(with_nan).any() and 0.9 < coverage(with_nan, np.sqrt(4.0 * variance + 25.0))[0] <= 1.0


def test_served_std_equals_the_members_spread_computed_in_torch():
    tensors = random_tensors(3, HIDDEN, weight_scale=1.0, members=5)
    fusion = LearnedFusion(Checkpoint(None, {k: np.asarray(v, float) for k, v in tensors.items()}, HIDDEN, ""))
    rng = np.random.default_rng(2)
    op = random_operating_points(rng, 400)
    pac, bru = random_model_outputs(rng, op)
    rel = random_relaxed(rng, op)
    fused, std = fusion.predict_batch(op, pac, bru, rel)
    net = net_from_tensors(tensors, HIDDEN, torch.float64)
    x = torch.as_tensor(build_features(op, pac, bru, rel, CONSTANTS))
    S = torch.as_tensor(force_scale(op["Fz"], op["road_friction"]))
    with torch.no_grad():
        members = net.member_forces(x, torch.as_tensor(pac), S).numpy()          # (K, N, 3)
        np.testing.assert_allclose(fused, net(x, torch.as_tensor(pac), S).numpy(), rtol=1e-12, atol=1e-8)
    a, b = tensors["calibration.std"][:, 0], tensors["calibration.std"][:, 1]
    expected = np.tile(b, (len(pac), 1))
    expected[:, [0, 1, 5]] = np.sqrt(a[[0, 1, 5]] ** 2 * members.var(axis=0) + b[[0, 1, 5]] ** 2)
    np.testing.assert_allclose(std, expected, rtol=1e-10)
    assert np.ptp(std[:, 0]) > 1.0                                       # it varies with the input
    # the node's per-wake-up path gives the same
    class Inp:
        def __init__(self, **kw):
            self.__dict__.update(kw)
    samples = [(Inp(**{k: float(v[i]) for k, v in op.items()}), tuple(pac[i]), tuple(bru[i]), rel[i, 0], rel[i, 1])
               for i in range(0, 400, 37)]
    many_fused, many_std = fusion.predict_many(samples)
    np.testing.assert_allclose(np.array(many_std), std[::37], rtol=1e-9)
    np.testing.assert_allclose(np.array(many_fused), fused[::37], rtol=1e-9, atol=1e-7)
