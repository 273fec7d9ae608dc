"""Tyre physics: pure numpy, importable with neither rclpy nor torch installed.

Modules:
- `tir`        TNO/TYDEX .tir property-file reader (`read_tir`, `TyreProperties`, `TirError`).
- `mf`         steady-state Magic Formula 5.2 / 6.1 / 6.2 after Pacejka (TVD 3rd ed.) and
               Besselink et al. (2010), with MFeval 4.0's choices (`MagicFormula`).
- `brush`      theoretical brush model, Pacejka TVD ch. 3 (`BrushParams`, `brush_forces`).
- `transient`  first-order relaxation-length slip dynamics (`relax_point`, `relax_sequence`).
- `blends`     the dissertation's linear and sigmoid blends (baselines for the fusion).
- `state`      the named-record state contract (channels, defaults, bad-input rules) shared by the
               node, the trainer, the bag export and the simulator.
- `wheel`      one wheel's Magic Formula + transient brush evaluation, shared by the node and
               the trainer so both compute exactly the same thing.
"""
