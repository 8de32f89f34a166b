# A site configuration for vehicles flown through PX4 or ArduPilot (their SITLs included):
# the autopilot's normalised thrust is linear in force and hovers at its own
# MPC_THR_HOVER / MOT_THST_HOVER (docs/firmware.md). Everything else is the default.
vehicle:
  thrust_map: linear
