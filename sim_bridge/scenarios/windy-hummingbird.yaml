# An example scenario for `madrc-offboard emulator --scenario FILE`: the paper's
# Section 5 test bed — a Hummingbird with 2.5° of attitude zero-drift, 20 % heavier
# than identified, the draft blower of Fig. 19 at (−1.4, 0, −0.5) blowing north,
# and a radio link that loses 2 % of its datagrams with 10 ± 5 ms of latency.
# Every key is optional; `madrc_offboard/schema.py` validates them like the
# service's configuration (unknown keys and out-of-range values are refused).
vehicle:
  mass_kg: 0.83                     # true mass (the controller believes 0.69)
initial:
  position_ned_m: [0.0, 0.0, 0.0]   # on the ground; the ground is at this down value
  yaw_deg: 0.0
noise:
  position_m: 0.005                 # Section 4's amplitudes
  attitude_rad: 0.02
  distribution: uniform
  seed: 1
disturbance:
  attitude_zero_drift_deg: [0.0, 2.5]   # Section 5.1
wind:
  enabled: true
  position_ned_m: [-1.4, 0.0, -0.5]
  direction_ned: [1.0, 0.0, 0.0]
  exit_speed_m_s: 20.8              # ≈ 10.4 m/s at X = −0.8 m, ≈ 5 m/s at the origin (Fig. 19)
link:
  uplink: {loss: 0.02, latency_ms: 10, jitter_ms: 5}
  downlink: {loss: 0.02, latency_ms: 10, jitter_ms: 5}
autopilot:
  flavour: px4
