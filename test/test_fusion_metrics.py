"""Metrics against hand-computed values."""
import math

import numpy as np
import pytest

from tyre_node.fusion.metrics import DISSERTATION_LABEL, as_json, channel_metrics, metrics_table, model_metrics


def test_hand_computed_channel():
    actual = np.array([100.0, -200.0, 50.0, 4.0])
    pred = np.array([110.0, -190.0, 40.0, 0.0])
    m = channel_metrics(pred, actual)
    err = np.array([10.0, 10.0, -10.0, -4.0])
    assert m.rmse == pytest.approx(math.sqrt((100 + 100 + 100 + 16) / 4))
    assert m.rmse_pct_peak == pytest.approx(100 * m.rmse / 200.0)
    ss_tot = np.sum((actual - actual.mean()) ** 2)
    assert m.r2 == pytest.approx(1 - np.sum(err ** 2) / ss_tot)
    assert m.max_error == 10.0
    # |actual| > 5 % of 200 = 10 N: the 4 N sample is excluded
    assert m.dissertation_samples == 3
    assert m.dissertation_accuracy_pct == pytest.approx(100 * np.mean([1 - 10 / 100, 1 - 10 / 200, 1 - 10 / 50]))
    assert m.samples == 4


def test_perfect_and_constant_reference():
    m = channel_metrics(np.ones(5) * 3, np.ones(5) * 3)
    assert m.rmse == 0 and m.max_error == 0 and math.isnan(m.r2)
    zeros = channel_metrics(np.zeros(3), np.zeros(3))
    assert math.isnan(zeros.dissertation_accuracy_pct) and zeros.dissertation_samples == 0


def test_model_metrics_table_and_json():
    rng = np.random.default_rng(0)
    actual = rng.normal(0, 1000, (100, 3))
    res = {"pacejka": model_metrics(actual + 10, actual), "fused": model_metrics(actual, actual)}
    assert res["pacejka"]["Fx"].rmse == pytest.approx(10.0)
    assert res["fused"]["Mz"].r2 == 1.0
    table = metrics_table(as_json(res))
    assert "| pacejka | Fy | 10.0 N |" in table and DISSERTATION_LABEL in table
    js = as_json({"m": {"Fx": channel_metrics(np.ones(3), np.ones(3))}})
    assert js["m"]["Fx"]["r2"] is None


def test_shape_mismatch_is_an_error():
    with pytest.raises(ValueError):
        channel_metrics(np.ones(3), np.ones(4))
