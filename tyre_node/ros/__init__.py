"""The rclpy node serving tyre forces over the topic contract of docs/DESIGN.md
(`tyre_node.contract`): a thin adapter over `tyre_node.core` (parameters, profiles, models),
which it declares and serves.

Modules:
- `node`         `TyreNode` and `run_node()` (what `tyre node` runs).
- `serving`      the serving loop: the wheels' subscriptions on one wait set, drained in batches.
- `diagnostics`  per-wheel counters, live RMSE against references, the DiagnosticArray.
- `remote`       another node's parameters (rclpy's AsyncParameterClient).
The hot-path CDR packing and decoding the node uses is `tyre_node.cdr` (a leaf: the offline replay
and the simulator use it too).
"""
