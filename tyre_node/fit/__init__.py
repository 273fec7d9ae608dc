"""`tyre fit`: refit the Magic Formula itself (scaling factors or coefficients) from recorded bags.

rclpy-free. Modules:
- `params`      what can be fitted: the presets (scaling, pure, combined, relaxation), the stage of each
                name (pure Fx, pure Fy, combined, Mz, relaxation), bounds, and the FITTYP filter;
- `data`        the replayed samples (through the node's physics, relaxation included), per-channel
                weights, the deterministic subsample, and the model's forces for a parameter vector;
- `solve`       the staged robust least squares (`scipy.optimize.least_squares`, trf, bounds, soft_l1);
- `uncertainty` Jacobian confidence intervals, correlations, identifiability, block bootstrap;
- `tirwrite`    the fitted .tir: the base file with values replaced in place, header, atomic write;
- `report`      report.md and the PNGs next to the fitted file.
"""
