"""Feature building and normalisation of the learned fusion, against hand-computed values."""
import math

import numpy as np

from tyre_node.fusion.features import (
    FEATURE_PARITY,
    FEATURE_SIGNS,
    FEATURES,
    FORCE_SCALE_FLOOR,
    MU_FLOOR,
    OUTPUT_SIGNS,
    SLIP_SCALE,
    Normalisation,
    build_features,
    force_scale,
)

from _fusion_helpers import CONSTANTS, random_model_outputs, random_operating_points, random_relaxed


def one_sample():
    op = {"Fz": np.array([5000.0]), "kappa": np.array([-0.05]), "alpha": np.array([0.1]),
          "gamma": np.array([0.02]), "Vx": np.array([20.0]), "P": np.array([2.4e5]),
          "phit": np.array([0.01]), "road_friction": np.array([0.7])}
    pac = np.array([[-2000.0, -1500.0, 40.0]])
    bru = np.array([[-1800.0, -1400.0, 30.0]])
    relaxed = np.array([[-0.04, 0.08]])
    return op, pac, bru, relaxed


def test_features_by_hand():
    op, pac, bru, relaxed = one_sample()
    x = dict(zip(FEATURES, build_features(op, pac, bru, relaxed, CONSTANTS)[0], strict=True))
    S = 0.7 * 5000.0
    unit = 0.7 * SLIP_SCALE
    assert math.isclose(x["kappa_mu"], math.atan(-0.05 / unit), rel_tol=1e-14)
    assert math.isclose(x["tan_alpha_mu"], math.atan(math.tan(0.1) / unit), rel_tol=1e-14)
    assert math.isclose(x["kappa_relaxed_mu"], math.atan(-0.04 / unit), rel_tol=1e-14)
    assert math.isclose(x["tan_alpha_relaxed_mu"], math.atan(math.tan(0.08) / unit), rel_tol=1e-14)
    assert x["gamma"] == 0.02 and x["phit"] == 0.01
    assert math.isclose(x["Fz_rel"], 5000.0 / CONSTANTS.FNOMIN, rel_tol=1e-15)
    assert math.isclose(x["P_rel"], 2.4e5 / CONSTANTS.NOMPRES, rel_tol=1e-15)
    assert math.isclose(x["pacejka_Fx_n"], -2000.0 / S, rel_tol=1e-15)
    assert math.isclose(x["pacejka_Mz_n"], 40.0 / (S * CONSTANTS.R0), rel_tol=1e-15)
    assert math.isclose(x["brush_Fy_n"], -1400.0 / S, rel_tol=1e-15)


def test_force_scale_and_mu_floors_keep_features_finite():
    assert force_scale(0.0, 1.0) == FORCE_SCALE_FLOOR
    assert force_scale(4000.0, 0.0) == FORCE_SCALE_FLOOR
    op, pac, bru, relaxed = one_sample()
    op = {**op, "road_friction": np.array([0.0]), "Fz": np.array([0.0])}
    x = build_features(op, pac * 0, bru * 0, relaxed, CONSTANTS)
    assert np.all(np.isfinite(x))
    assert math.isclose(x[0, 0], math.atan(-0.05 / (MU_FLOOR * SLIP_SCALE)))


def test_mirror_signs_follow_parities():
    # identity, kappa mirror, lateral mirror, both
    for row, (k, a) in zip(FEATURE_SIGNS, ((0, 0), (1, 0), (0, 1), (1, 1)), strict=True):
        for f, sign in zip(FEATURES, row, strict=True):
            flipped = (FEATURE_PARITY[f] == "k" and k) or (FEATURE_PARITY[f] == "a" and a)
            assert sign == (-1.0 if flipped else 1.0), f
    assert OUTPUT_SIGNS.tolist() == [[1, 1, 1], [-1, 1, 1], [1, -1, -1], [-1, -1, -1]]


def test_mirrored_inputs_give_mirrored_features():
    rng = np.random.default_rng(3)
    op = random_operating_points(rng, 200)
    pac, bru = random_model_outputs(rng, op)
    rel = random_relaxed(rng, op)
    x = build_features(op, pac, bru, rel, CONSTANTS)
    lateral = {**op, "alpha": -op["alpha"], "gamma": -op["gamma"], "phit": -op["phit"]}
    flip_lat = np.array([1.0, -1.0, -1.0])
    x_lat = build_features(lateral, pac * flip_lat, bru * flip_lat, rel * [1, -1], CONSTANTS)
    np.testing.assert_allclose(x_lat, x * FEATURE_SIGNS[2], rtol=0, atol=1e-15)
    longitudinal = {**op, "kappa": -op["kappa"]}
    flip_lon = np.array([-1.0, 1.0, 1.0])
    x_lon = build_features(longitudinal, pac * flip_lon, bru * flip_lon, rel * [-1, 1], CONSTANTS)
    np.testing.assert_allclose(x_lon, x * FEATURE_SIGNS[1], rtol=0, atol=1e-15)


def test_normalisation_centres_even_features_only_and_commutes_with_mirrors():
    rng = np.random.default_rng(4)
    op = random_operating_points(rng, 1000)
    pac, bru = random_model_outputs(rng, op)
    x = build_features(op, pac, bru, random_relaxed(rng, op), CONSTANTS)
    norm = Normalisation.fit(x)
    z = (x - norm.center) / norm.scale  # the class's definition, as network.py applies it
    for i, f in enumerate(FEATURES):
        if FEATURE_PARITY[f]:
            assert norm.center[i] == 0.0
            assert math.isclose(np.sqrt(np.mean(z[:, i] ** 2)), 1.0, rel_tol=1e-9)
        else:
            assert abs(z[:, i].mean()) < 1e-9 and math.isclose(z[:, i].std(), 1.0, rel_tol=1e-9)
    for signs in FEATURE_SIGNS:
        np.testing.assert_allclose((x * signs - norm.center) / norm.scale, z * signs, atol=1e-12)


def test_constant_feature_is_not_divided_by_zero():
    x = np.ones((50, len(FEATURES)))
    norm = Normalisation.fit(x)
    assert np.all(norm.scale == 1.0)
    assert np.all(np.isfinite((x - norm.center) / norm.scale))
