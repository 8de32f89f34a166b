# The paper's unit ramp (Section 4, Fig. 3): take off to 1 m, hover, move 1 m north at
# 1 m/s, hold, land. `make demo` flies it against the emulator.
takeoff_altitude: 1.0
segments:
  - hold: {duration: 3.0}
  - ramp: {to: [1.0, 0.0, -1.0], speed: 1.0}
  - hold: {duration: 5.0}
land: true
