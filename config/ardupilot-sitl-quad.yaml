# A site configuration for ArduCopter SITL's default quadrotor (--model quad): the
# autopilot's linear thrust (docs/firmware.md) and the frame's momentum drag,
# mdrag_coef·√(T·ρ·A)/m = 0.2·√(29.4 N·1.225 kg/m³·0.385 m²)/3 kg ≈ 0.25 /s
# (libraries/SITL/SIM_Frame.cpp). Written by hand from the simulator's frame model:
# what `identify` (issue 8) is to measure in flight.
vehicle:
  thrust_map: linear
  drag_per_s: 0.25
