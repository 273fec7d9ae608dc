# tyre_node default profile: `tyre node --ros-args --params-file config/tyre_node.yaml`
#
# Relative file paths (pacejka.tir_file, fusion.checkpoint) resolve against THIS file's folder
# first, then against the package's config folder (config/ in a checkout, share/tyre_node/config
# when installed). record.dir is relative to the working directory.
# These are also the built-in defaults: `tyre node` with no params file behaves the same.
# Floats must be written with a decimal point (ROS parameters are strictly typed).
# Units: SI, angles in radians, ISO-W axes.
/**:
  ros__parameters:
    wheels: [fl, fr, rl, rr]          # topics wheels/<w>/state, wheels/<w>/force/{pacejka,brush,fused}
    frame_prefix: "wheel_"            # output header.frame_id = frame_prefix + wheel name
    model_dirs: ""                    # more folders model files may come from, ":"-separated (read-only)
    qos.depth: 100                    # reliable, keep-last depth of every topic
    diagnostics.period: 1.0           # s between /diagnostics messages
    diagnostics.rmse_window: 1000     # latest state/reference pairs per wheel in the live RMSE
    diagnostics.log_throttle: 5.0     # s between repeated bad-input log lines (per wheel and reason)

    pacejka.tir_file: "tyres/PacejkaBook_Defaults.tir"   # 205/60R15, MF 6.1, FNOMIN 4000 N
    pacejka.use_mode: 111             # MFeval useMode digits (limit checks / combined slip / turn slip)
    pacejka.transient: false          # true: Magic Formula on the relaxed (transient) slips
    transient.max_gap: 0.1            # s: a longer stamp gap, or a jump back, restarts the slip state
    transient.relaxation: "nonlinear" # chord relaxation length, sigma_kappa faded below 5 m/s, inputs
                                      # ramped between samples; linear: sigma = K/C, the newest sample held
                                      # (physics/wheel.py, docs/FUSION.md)

    brush.mode: "derived"             # derived: brush twin of the MF at each load (same slip stiffness,
                                      # friction and contact length); explicit: the values below
    brush.cpx: 0.0                    # N/m^2, tread stiffness per unit length (explicit mode;
                                      # magnitudes: the signs follow the .tir's slip stiffnesses)
    brush.cpy: 0.0                    # N/m^2
    brush.a: 0.0                      # m, contact half length
    brush.mu_x: 0.0
    brush.mu_y: 0.0

    fusion.method: "learned"          # learned | linear | sigmoid | pacejka | brush
    fusion.checkpoint: "fusion/default.safetensors"  # safetensors + JSON, trained for the default
                                      # tyre by `tyre train --sim-default` (see config/fusion/README.md)
    fusion.publish_std: true          # learned: also publish force/fused_std (its standard deviation)
    fusion.linear.w: 0.5              # linear: F = w*F_pacejka + (1-w)*F_brush
    fusion.sigmoid.s: 10.0            # sigmoid: w = 1/(1+exp(-s*(F_pacejka - c))), forces in N
    fusion.sigmoid.c: 0.5

    # Values of the optional state channels when a state does not carry them.
    defaults.inclination_angle: 0.0   # rad
    defaults.longitudinal_speed: 0.0  # m/s; 0.0 = the .tir's LONGVL
    defaults.pressure: 0.0            # Pa;  0.0 = the .tir's INFLPRES (NOMPRES if absent)
    defaults.turn_slip: 0.0           # 1/m
    defaults.road_friction: 1.0       # scales LMUX and LMUY

    # Beyond these a state is garbage and dropped (counted in /diagnostics). Inside them but
    # beyond the .tir's own ranges, the Magic Formula's limit checks clamp and flag it instead.
    bad_input.max_vertical_load: 100000.0   # N
    bad_input.max_abs_slip_ratio: 10.0
    bad_input.max_abs_slip_angle: 1.5707963267948966  # rad
    bad_input.max_abs_speed: 150.0          # m/s
    bad_input.max_abs_angular_speed: 2000.0 # rad/s
    bad_input.min_road_friction: 0.001      # below it the MF degenerates (NaN Mz): dropped
    bad_input.max_channels: 64              # a state has ~10; more are refused before the names are read
    bad_input.max_state_bytes: 8192         # CDR bytes; a larger state is refused unread (not recorded)
    bad_input.max_abs_reference: 1000000.0  # N, N·m: a larger reference is refused (live RMSE)

    record.enabled: true              # record inputs, outputs, /diagnostics and parameter events
    record.dir: "bags"                # relative to the working directory
    record.max_bytes: 536870912       # rotate above 512 MiB
    record.max_duration: 3600.0       # s, rotate after
    record.flush_period: 0.5          # s between chunk flushes (what a crash can lose at most)
    record.queue_size: 100000         # messages buffered before the recorder drops (counted)
    record.compression: "zstd"        # zstd | lz4 | none
