"""The node's view of a wheel state (sensor_msgs/JointState used as a named record).

The contract itself (channel names, the WheelInput field each feeds, required channels, defaults,
bad-input limits and `parse_state`) lives in `tyre_node.physics.state`, the one place every layer
reads it from; this module re-exports it so the node's imports stay `tyre_node.ros.state_msg`.
"""
from __future__ import annotations

from tyre_node.physics.state import *  # noqa: F403 - the re-export is the point
from tyre_node.physics.state import __all__  # noqa: F401
