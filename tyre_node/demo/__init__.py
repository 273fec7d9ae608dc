"""`tyre demo`, the main job end to end on one machine: a product command, one package.

Modules:
- `main`     the command (`HELP`, `add_arguments`, `run`) and its stages, in order.
- `physics`  stage 1: Magic Formula vs brush plots (no ROS).
- `sweep`    stage 2: a scripted slip sweep of the running node over DDS.
- `drive`    the simulator driving a plan of manoeuvres on ROS 2, on a thread (`DriveRun`).
- `live`     the monitor: the node's /diagnostics and parameters, the one-line live summary.
- `report`   the offline evaluation, the one table printer, the plots and the report's README.md.
- `procs`    child processes (node, trainer) in their own process groups, always stopped: the
             package's one process supervisor (the test harness builds on it).
"""
