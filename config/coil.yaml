# The coil and its supplies (coil_driver_node). SI units throughout.
#
# A coil is a list of axes, each a Helmholtz pair with its own winding, supply, thermal mass and
# limits; the coil-wide limits (field magnitude, total power, temperature, rates, times) follow.
# This file is the paper's lab: ONE pair on the vertical axis. Its field points along -y for a
# positive current, so the signed field_tesla of docs/contract.md is k * I. config/coil_3axis.yaml is a
# three-axis example.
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
#   at 10 mT: P = I^2 R = 4.45^2 * 4.8 = 95 W cold, V = 21.4 V; hot (80 degC) 5 A needs 5.9 ohm * 5 A
#   = 29 V -> a 30 V / 5 A bipolar supply.
#   thermal: ~3.2 kg copper + former ~ 1500 J/K, 0.5 K/W to ambient (natural convection of a 200 mm
#   pair) -> time constant 750 s. Copper's resistance rises 0.393 %/K, so the power rises as the coil
#   warms: held at 10 mT the pair settles at 84.5 degC (92 degC at 10.5 mT; thermal.py solves it
#   exactly), ABOVE the 80 degC limit (class-B enamel is rated far higher; 80 degC protects the
#   specimen). Continuous operation is safe up to 9.6 mT (steady 79 degC = the limit less the 1 K
#   margin). Above that the limit is time: from 25 degC the pair may hold 10.5 mT for 1535 s before
#   it reaches 79 degC, so the driver holds a final field for at most max_hold_s = 1200 s and then
#   ramps it to zero, and limits.py rejects a goal whose predicted temperature, over the whole goal
#   and that hold, would pass max_temperature_c - thermal_margin_k.
axes:
  - name: y
    direction: [0.0, -1.0, 0.0]   # field of a positive current, in tentacle_base (the one-axis coil: along -y)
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
      # field_constant_tesla_per_a: a calibrated value; absent, k comes from the winding (above)
    supply:
      max_voltage_v: 30.0           # compliance voltage of the bipolar supply
      max_current_a: 5.0
    thermal:
      ambient_c: 25.0
      heat_capacity_j_per_k: 1500.0
      thermal_resistance_k_per_w: 0.5   # time constant = 0.5 * 1500 = 750 s
    limits:
      max_field_tesla: 0.0105       # |field| this axis may make (k |I|)
      max_current_a: 5.0            # |current| of this axis (at most the supply's)

# Safety limits of the whole coil: with each axis's limits above, the one place that says what the
# coil may do (limits.py reads and checks all of them).
limits:
  max_field_tesla: 0.0105       # |B| of any setpoint (the vector's magnitude)
  max_total_power_w: 150.0      # I^2 R summed over the axes, at the hot resistance (max_temperature_c)
  overpower_margin_w: 5.0       # a measured total power above max_total_power_w + margin is a fault
  max_rate_tesla_per_s: 0.05    # slew limit of |dB/dt|; a goal's max_rate_tesla_per_s may be lower, never higher
  min_rate_tesla_per_s: 1.0e-5  # a goal asking for a slower ramp is rejected (10 uT/s: 10.5 mT in 17.5 min)
  max_temperature_c: 80.0       # over-temperature fault above this (every axis)
  thermal_margin_k: 1.0         # a goal is accepted only if its predicted peak stays this far below
  reset_temperature_c: 70.0     # a fault may be reset only below this
  max_dwell_s: 3600.0
  max_hold_s: 1200.0            # after a goal (or a cancel that holds) the field is held this long, then ramped to zero
  max_goal_duration_s: 14400.0  # ramps + settling + dwells of one goal (4 h); longer goals are rejected
  max_setpoints: 1000
  current_tracking_error_a: 0.25  # supply-limit fault: |I - I_cmd| beyond this while voltage-limited ...
  supply_limit_time_s: 0.1        # ... for longer than this
  overcurrent_margin_a: 0.25      # a measured |I| above an axis's max_current_a + margin is a fault

# The tentacle's place in the coil, for the uniformity diagnostic (L = 42 mm, hanging on the axis).
workspace:
  tentacle_length_m: 0.042
  clamp_offset_m: 0.021         # the clamp sits this far above the coil centre (tentacle centred)
  lateral_extent_m: 0.021       # the tip may swing this far off the axis (half the length)

# Options per backend (the node's `backend` parameter picks one; see backends/__init__.py).
backends:
  sim:
    current_noise_a: 0.001      # 1-sigma read-back noise of each axis's current
    voltage_noise_v: 0.01
    temperature_noise_c: 0.05
    max_substep_s: 0.001        # integration step of the L/R and thermal models
    seed: 0
  scpi:                         # programmable supplies over VISA (-p backend:=scpi; docs/rig.md)
    model: kepco_bop            # command table: kepco_bop, keysight_n6700, tdk_genesys, or one under models:
    # one VISA resource per axis, in the order of `axes`: TCPIP0::HOST::PORT::SOCKET (LAN, raw socket),
    # ASRL/dev/ttyUSB0::INSTR (serial), USB0::0x0957::0x...::INSTR (USBTMC). The default is the
    # supply simulator's (`tentacle-sim-supply --port 5025`).
    resources: ["TCPIP0::127.0.0.1::5025::SOCKET"]
    timeout_s: 0.5              # a reply later than this is a fault (the goal ends, reset_fault reconnects)
    visa_library: "@py"         # pyvisa-py; "@ivi" for a vendor VISA
    read_termination: "\n"
    write_termination: "\n"
    baud_rate: 9600             # serial links only
    error_poll_period_s: 0.2    # SYST:ERR? this often; any error there is a fault
    voltage_limited_fraction: 0.98  # |V| >= this x max_voltage_v counts as at compliance
    # a supply of your own: a table under models: starts from the built-in it names as base and
    # overrides the commands it gives, e.g.
    # models:
    #   my_genesys_with_relay:
    #     base: tdk_genesys
    #     polarity_command: "DIG:DATA {state}"   # the relay on the supply's digital output
    #     polarity_positive: "0"
    #     polarity_negative: "1"
    #     relay_switch_below_a: 0.02           # flip only below this measured current
    #     relay_settle_s: 0.02                 # no current until the contacts settled
