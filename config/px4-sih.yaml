# A site configuration for PX4's SIH quadrotor (PX4 SITL, PX4_SIM_MODEL=sihsim_quadx):
# the autopilot's linear thrust (docs/firmware.md) and the vehicle's known linear drag,
# SIH_KDV / SIH_MASS = 1.0 N/(m/s) / 1.0 kg (src/modules/simulation/simulator_sih).
# Written by hand from SIH's parameters: what `identify` (issue 8) is to measure in flight.
vehicle:
  thrust_map: linear
  drag_per_s: 1.0
