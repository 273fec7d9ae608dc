"""The rclpy node serving tyre forces over the topic contract of docs/DESIGN.md
(`tyre_node.contract`): a thin adapter over `tyre_node.core` (parameters, profiles, models),
which it declares and serves.

Modules:
- `node`         `TyreNode` and `run_node()` (what `tyre node` runs).
- `serving`      the serving loop: the wheels' subscriptions on one wait set, drained in batches.
- `diagnostics`  per-wheel counters, live RMSE against references, the DiagnosticArray.
- `cdr`          direct CDR decoding / packing of the hot-path messages (checked against rclpy).
- `harness`      drive a node from outside (child process + client over DDS): tests, bench, demo.
- `demo_sweep`   the scripted slip sweep used by `tyre demo`.
"""
