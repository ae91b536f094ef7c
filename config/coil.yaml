# The Helmholtz pair and its supply (coil_driver_node). SI units throughout.
#
# The paper used a DXHC10-200 Helmholtz coil ("200 mm class": ~200 mm coil diameter, +-10 mT).
# We do not have its data sheet; the numbers below are an assumed pair that gives that field, worked out
# from the winding so that every number follows from the others:
#   field constant k = (4/5)^(3/2) mu0 N / R = 0.7155 * 1.2566e-6 * 250 / 0.100 = 2.248e-3 T/A
#   -> 10 mT needs 4.45 A, the 5 A current limit gives 11.2 mT (the field limit, 10.5 mT, binds first).
#   wire: 1.2 mm enamelled copper (1.13 mm^2), 2 x 250 turns x 0.628 m = 314 m -> 4.8 ohm at 20 degC.
#   inductance: each coil mu0 N^2 R (ln(8R/a) - 2) with a ~10 mm winding pack = 18.7 mH, mutual ~3.1 mH
#   (elliptic-integral formula for coaxial loops R apart), in series 2 (18.7 + 3.1) ~ 45 mH
#   -> L/R time constant ~ 9.4 ms.
#   at 10 mT: P = I^2 R = 4.45^2 * 4.8 = 95 W, V = 21.4 V; hot (80 degC) 5 A needs 5.9 ohm * 5 A = 29 V
#   -> a 30 V / 5 A bipolar supply.
#   thermal: ~3.2 kg copper + former ~ 1500 J/K, 0.5 K/W to ambient (natural convection of a 200 mm
#   pair) -> time constant 750 s; 95 W continuous settles 47 K above ambient (72 degC at 25 degC),
#   below the 80 degC limit (class-B enamel is rated far higher; 80 degC protects the specimen).
coil:
  name: DXHC10-200 (assumed)
  turns_per_coil: 250
  radius_m: 0.100               # mean winding radius R
  separation_m: 0.100           # distance between the coil planes (= R for a Helmholtz pair)
  resistance_ohm: 4.8           # both coils in series, at reference_temperature_c
  reference_temperature_c: 20.0
  resistance_tempco_per_k: 0.00393  # copper
  inductance_h: 0.045           # both coils in series, incl. mutual inductance
  field_constant_uncertainty_rel: 0.005  # 1-sigma calibration of k (reported as field covariance)

supply:
  max_voltage_v: 30.0           # compliance voltage of the bipolar supply
  max_current_a: 5.0

thermal:
  ambient_c: 25.0
  heat_capacity_j_per_k: 1500.0
  thermal_resistance_k_per_w: 0.5   # time constant = 0.5 * 1500 = 750 s

# Safety limits: the one place that says what the coil may do (limits.py reads these).
limits:
  max_field_tesla: 0.0105       # |field_tesla| of any setpoint
  max_current_a: 5.0            # |current| of any setpoint (after the field constant)
  max_rate_tesla_per_s: 0.05    # slew limit; a goal's max_rate_tesla_per_s may be lower, never higher
  max_temperature_c: 80.0       # over-temperature fault above this
  reset_temperature_c: 70.0     # a fault may be reset only below this
  max_dwell_s: 3600.0
  max_setpoints: 1000
  current_tracking_error_a: 0.25  # supply-limit fault: |I - I_cmd| beyond this while voltage-limited ...
  supply_limit_time_s: 0.1        # ... for longer than this
  overcurrent_margin_a: 0.25      # a measured |I| above max_current_a + margin is a fault

# The tentacle's place in the coil, for the uniformity diagnostic (SPEC: L = 42 mm, hanging on the axis).
workspace:
  tentacle_length_m: 0.042
  clamp_offset_m: 0.021         # the clamp sits this far above the coil centre (tentacle centred)
  lateral_extent_m: 0.021       # the tip may swing this far off the axis (half the length)

# Options per backend (the node's `backend` parameter picks one; see backends/__init__.py).
backends:
  sim:
    current_noise_a: 0.001      # 1-sigma read-back noise of the current
    voltage_noise_v: 0.01
    temperature_noise_c: 0.05
    max_substep_s: 0.001        # integration step of the L/R and thermal models
    seed: 0
