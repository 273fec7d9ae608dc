"""The rclpy node serving tyre forces over the topic contract of docs/DESIGN.md.

Modules:
- `state_msg`    JointState named-record parsing and the bad-input reasons (no rclpy needed).
- `params`       parameter declaration, validation and profile path resolution.
- `models`       the immutable model bundle built from parameters and swapped atomically.
- `diagnostics`  per-wheel counters, live RMSE against references, the DiagnosticArray.
- `node`         `TyreNode` and `run_node()` (what `tyre node` runs).
- `serving`      the serving loop: the wheels' subscriptions on one wait set, drained in batches.
- `cdr`          direct CDR decoding / packing of the hot-path messages (checked against rclpy).
- `harness`      drive a node from outside (child process + client over DDS): tests, bench, demo.
- `demo_sweep`   the scripted slip sweep used by `tyre demo`.
"""
