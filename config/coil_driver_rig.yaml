# Parameters of the coil_driver on a real rig (config/lab_rig.yaml): the same as coil_driver.yaml but
# on the scpi backend. The supplies (resources, model, timeouts) are in the coil file, backends.scpi.
coil_driver:
  ros__parameters:
    autostart: true                 # configure + activate at start (the launcher relies on it)
    backend: scpi                   # the supplies of config/coil.yaml: backends.scpi (docs/rig.md)
    coil_config_file: ""            # empty: config/coil.yaml of this checkout (config/coil_3axis.yaml: three axes)
    frame_id: tentacle_base
    cancel_behaviour: ramp_to_zero  # or 'hold'
    control_rate_hz: 100.0
    field_rate_hz: 50.0
    state_rate_hz: 10.0
    diagnostics_rate_hz: 1.0
    feedback_rate_hz: 30.0          # >= 20 Hz (range enforces it)
    settle_tolerance_rel: 0.005     # settled within max(0.5 % of the setpoint, 10 uT)
    settle_tolerance_abs_tesla: 1.0e-5
    settle_timeout_s: 2.0
    shutdown_ramp_timeout_s: 5.0
