"""Learned fusion of the Magic Formula and the brush model: features, network, training, serving.

Modules (only `network` and `train` import torch; the node's serving path never does):
- `features`    operating point + model outputs -> friction-relative features, parities, normalisation.
- `network`     the torch `FusionNet`: an ensemble of residuals on the Magic Formula (a symmetric part and
                an asymmetric head under a prior) with the physics guard.
- `uncertainty` the fused force's standard deviation: the ensemble's spread, calibrated post hoc.
- `checkpoint`  safetensors + JSON checkpoints, validated on load (`CheckpointError`); never a pickle.
- `inference`   `load_fusion(path) -> LearnedFusion`: numpy forward pass (force and std) for the node's hot path.
- `dataset`     bags -> per-wheel replay through `tyre_node.physics.wheel` -> paired samples (and their slips
                replayed again by another wheel model: `relaxed_by`).
- `refit`       physics first: the Magic Formula refit on the training bags that the network sits on.
- `relaxation_scale` the fused path's relaxation lengths, one factor per direction fitted on the training bags.
- `channels`    reference channels that are not measured: left out of the loss, the MF's value served.
- `metrics`     RMSE, RMSE % of peak, R^2, max error, the dissertation's (restricted) accuracy.
- `train`       deterministic, early-stopped training; single process or torchrun/DDP.
- `evaluate`    the generalisation suite (`tyre eval`): plants x folds, excess RMSE over the noise floor.
- `report`      report.md + PNGs next to a checkpoint.
- `simbags`     simulator runs written as real MCAP bags (the inputs a live recording would hold).
"""
