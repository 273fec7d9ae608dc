"""Training on synthetic arrays: deterministic with a seed, and it learns a known mismatch."""
import numpy as np

from tyre_node.fusion.features import build_features, force_scale
from tyre_node.fusion.train import Arrays, TrainConfig, fit

from _fusion_helpers import CONSTANTS, random_model_outputs, random_operating_points, random_relaxed


def arrays(seed: int, n: int) -> Arrays:
    rng = np.random.default_rng(seed)
    op = random_operating_points(rng, n)
    pac, bru = random_model_outputs(rng, op)
    rel = random_relaxed(rng, op)
    # "reality": 8 % more longitudinal and 6 % less lateral force than the MF, and a blend towards the brush
    ref = pac * [1.08, 0.94, 1.0] + 0.2 * (bru - pac) + rng.normal(0, 5.0, pac.shape) * [1, 1, 0.1]
    return Arrays(build_features(op, pac, bru, rel, CONSTANTS), pac, force_scale(op["Fz"], op["road_friction"]), ref)


CFG = dict(max_epochs=6, patience=10, batch_size=256, progress=False, hidden=(16, 16))


def test_same_seed_same_weights_other_seed_other_weights():
    train, val = arrays(1, 3000), arrays(2, 800)
    a = fit(train, val, CONSTANTS, TrainConfig(seed=5, **CFG))
    b = fit(train, val, CONSTANTS, TrainConfig(seed=5, **CFG))
    c = fit(train, val, CONSTANTS, TrainConfig(seed=6, **CFG))
    for k in a.tensors:
        np.testing.assert_array_equal(a.tensors[k], b.tensors[k])
    assert any(not np.array_equal(a.tensors[k], c.tensors[k]) for k in a.tensors if k.startswith("mlp."))
    assert [h["val_loss"] for h in a.history] == [h["val_loss"] for h in b.history]


def test_learns_a_known_mismatch_and_early_stops():
    train, val = arrays(3, 8000), arrays(4, 2000)
    res = fit(train, val, CONSTANTS, TrainConfig(seed=0, max_epochs=80, patience=6, batch_size=256,
                                                 progress=False, hidden=(32, 32)))
    from tyre_node.fusion.checkpoint import Checkpoint
    from tyre_node.fusion.inference import LearnedFusion

    rng = np.random.default_rng(4)
    op = random_operating_points(rng, 2000)
    pac, bru = random_model_outputs(rng, op)
    rel = random_relaxed(rng, op)
    fused = LearnedFusion(Checkpoint(None, {k: np.asarray(v, float) for k, v in res.tensors.items()},
                                     res.hidden, "")).fuse_batch(op, pac, bru, rel)
    rmse_fused = np.sqrt(np.mean((fused - val.reference) ** 2, axis=0))
    rmse_mf = np.sqrt(np.mean((pac - val.reference) ** 2, axis=0))
    assert np.all(rmse_fused[:2] < 0.3 * rmse_mf[:2]), (rmse_fused, rmse_mf)
    assert res.best_epoch <= res.epochs_run
    assert res.history[res.best_epoch - 1]["val_loss"] == min(h["val_loss"] for h in res.history)
