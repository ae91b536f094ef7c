# A three-axis Helmholtz coil (coil_driver_node with -p coil_config_file:=config/coil_3axis.yaml).
# SI units throughout; the format is that of config/coil.yaml (read it first).
#
# Modelled on a published 3-axis Helmholtz system driven from ROS 2: three nested pairs with centre
# field constants 0.542 / 1.07 / 0.633 mT/A and a 22 mT maximum. We have its constants, not its
# drawings: the radii, windings, supplies and thermal numbers below are assumed so that every number
# follows from the others.
#   nested pairs (Helmholtz spacing): y inner R = 0.100 m, z middle 0.140 m, x outer 0.170 m;
#   turns N = k R / ((4/5)^(3/2) mu0) -> y 119, z 99, x 102 (the Biot–Savart shape of the field over
#   the tentacle uses them; its size is the calibrated constant).
#   22 mT needs x 40.6 A, y 20.6 A, z 34.8 A: supplies 30 V / 42 A, 40 V / 22 A, 30 V / 36 A with
#   heavy windings (0.5, 1.2, 0.6 ohm at 20 degC; hot at 80 degC the limit currents need 25, 31,
#   26 V). L/R: 4 / 6 / 5 mH -> 8.0 / 5.0 / 8.3 ms.
#   thermal: forced-air pairs, 6000 J/K and 0.08 K/W each (time constant 480 s). With copper's
#   temperature coefficient, 22 mT held on y settles at 74 degC (continuous); on x it would settle at
#   116 degC and on z at 102 degC, so 22 mT along x may be held for 586 s from 25 degC before 79 degC:
#   max_hold_s is 300 s here, and limits.py rejects a goal whose whole plan would pass 79 degC.
#   total: 1200 W in the hot windings (the mains budget of the three supplies).
# Axis directions: a positive current points the field along +x, -y (docs/contract.md: the one-axis field_tesla
# direction) and +z of tentacle_base.
axes:
  - name: x
    direction: [1.0, 0.0, 0.0]
    coil:
      name: outer pair (assumed)
      turns_per_coil: 102
      radius_m: 0.170
      separation_m: 0.170
      resistance_ohm: 0.5
      reference_temperature_c: 20.0
      resistance_tempco_per_k: 0.00393
      inductance_h: 0.004
      field_constant_uncertainty_rel: 0.005
      field_constant_tesla_per_a: 0.542e-3
    supply: {max_voltage_v: 30.0, max_current_a: 42.0}
    thermal: {ambient_c: 25.0, heat_capacity_j_per_k: 6000.0, thermal_resistance_k_per_w: 0.08}
    limits: {max_field_tesla: 0.022, max_current_a: 41.0}
  - name: y
    direction: [0.0, -1.0, 0.0]
    coil:
      name: inner pair (assumed)
      turns_per_coil: 119
      radius_m: 0.100
      separation_m: 0.100
      resistance_ohm: 1.2
      reference_temperature_c: 20.0
      resistance_tempco_per_k: 0.00393
      inductance_h: 0.006
      field_constant_uncertainty_rel: 0.005
      field_constant_tesla_per_a: 1.07e-3
    supply: {max_voltage_v: 40.0, max_current_a: 22.0}
    thermal: {ambient_c: 25.0, heat_capacity_j_per_k: 6000.0, thermal_resistance_k_per_w: 0.08}
    limits: {max_field_tesla: 0.022, max_current_a: 21.0}
  - name: z
    direction: [0.0, 0.0, 1.0]
    coil:
      name: middle pair (assumed)
      turns_per_coil: 99
      radius_m: 0.140
      separation_m: 0.140
      resistance_ohm: 0.6
      reference_temperature_c: 20.0
      resistance_tempco_per_k: 0.00393
      inductance_h: 0.005
      field_constant_uncertainty_rel: 0.005
      field_constant_tesla_per_a: 0.633e-3
    supply: {max_voltage_v: 30.0, max_current_a: 36.0}
    thermal: {ambient_c: 25.0, heat_capacity_j_per_k: 6000.0, thermal_resistance_k_per_w: 0.08}
    limits: {max_field_tesla: 0.022, max_current_a: 35.0}

limits:
  max_field_tesla: 0.022        # |B| of any setpoint
  max_total_power_w: 1200.0
  overpower_margin_w: 20.0
  max_rate_tesla_per_s: 0.05
  min_rate_tesla_per_s: 1.0e-5
  max_temperature_c: 80.0
  thermal_margin_k: 1.0
  reset_temperature_c: 70.0
  max_dwell_s: 3600.0
  max_hold_s: 300.0
  max_goal_duration_s: 14400.0
  max_setpoints: 1000
  current_tracking_error_a: 1.0
  supply_limit_time_s: 0.1
  overcurrent_margin_a: 1.0

workspace:
  tentacle_length_m: 0.042
  clamp_offset_m: 0.021
  lateral_extent_m: 0.021

backends:
  sim:
    current_noise_a: 0.005      # larger supplies, noisier read-back
    voltage_noise_v: 0.02
    temperature_noise_c: 0.05
    max_substep_s: 0.001
    seed: 0
    # the pairs as built point a little off the directions above (the driver does not know):
    direction_errors: {x: [0.0, 0.004, 0.0], z: [0.003, 0.0, 0.0]}
  scpi:                         # one supply per axis, in the order x, y, z (docs/rig.md)
    model: kepco_bop
    resources:                  # the supply simulator's: `tentacle-sim-supply --port 5025 --coil-config config/coil_3axis.yaml`
      - "TCPIP0::127.0.0.1::5025::SOCKET"
      - "TCPIP0::127.0.0.1::5026::SOCKET"
      - "TCPIP0::127.0.0.1::5027::SOCKET"
    timeout_s: 0.5
    visa_library: "@py"
    error_poll_period_s: 0.2
