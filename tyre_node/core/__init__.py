"""The node's configuration and models without ROS: what the node, the trainer, the simulator and
the demo share. Imports no rclpy and no ROS message package (test/test_layers.py checks it);
`tyre_node.ros` is the thin adapter that declares these parameters and serves these models.

Modules:
- `params`    the parameter table (names, defaults, ranges, descriptions), its validation into an
              immutable `NodeConfig`, and model path resolution against profile folders.
- `profiles`  ROS params files read without ROS; the physics a profile makes.
- `models`    the immutable model bundle (Magic Formula + brush + fusion) built from a `NodeConfig`.
"""
