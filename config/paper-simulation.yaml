# madrc-offboard — the paper's simulation parameters (Table 1, Section 4).
#
# Faithful to the paper: no tilt limit (89° never binds: full thrust cannot hold
# altitude beyond ~76°), the full thrust range, Eq. 14's ESO gains, Eq. 29 without
# feed-forward, Eq. 15's horizon (N_L − 1 roll-out steps after the ESO update = 6),
# b = U1/m as modelled. The ADRC gains are Section 4's ITAE-tuned k_p = 1.2, k_d = 5.1.
# The paper controls x and y only; the altitude channel is ours (NOTES.md §6).
# Not meant for flight: see config/default.yaml.

vehicle:  # The identified vehicle model (Sections 2 and 5.2): what the controller believes.
  mass_kg: 0.69  # vehicle mass m [kg] [0.05, 100.0]; Section 5.2
  gravity_m_s2: 9.81  # gravity g [m/s²] [9.7, 9.9]; Eq. 2
  rotor_count: 4  # rotors sharing U1 (Tr = U1/rotors) [-] [1, 16]; Eq. 32
  thrust_curve_a_n: 1.4634  # rotor thrust curve Tr = a·Tc² + b·Tc + c: a [N] (0.0, 100.0]; Fig. 11, Eq. 32
  thrust_curve_b_n: 0.6537  # thrust curve: b [N] [0.0, 100.0]; Fig. 11, Eq. 32
  thrust_curve_c_n: 0.1047  # thrust curve: c [N] [0.0, 100.0]; Fig. 11, Eq. 32
  attitude_time_constant_s: 0.08  # attitude loop time constant T [s] [0.005, 1.0]; Eq. 6
  attitude_delay_s: 0.12  # attitude loop input delay τ [s] [0.0, 1.0]; Eq. 6
  thrust_delay_steps: 2  # thrust delay N_U: U1(k+N_U) = U1*(k) [control periods] [1, 20]; Section 2.2
  drag_per_s: 0.0  # known linear drag per unit mass, a = … − d·v (PX4's SIH quadrotor: SIH_KDV / SIH_MASS = 1.0); 0 leaves all drag to the ESO's disturbance [1/s] [0.0, 5.0]; ours; Eq. 2
  thrust_map: eq32  # MAVLink thrust: eq32 = Eq. 32's rotor command Tc/2 (the paper's vehicle); linear = the autopilot's normalised thrust, linear in force (PX4, ArduPilot), hovering at the autopilot's MPC_THR_HOVER / MOT_THST_HOVER, else at hover_thrust [-] eq32 | linear; Eq. 32; issue 7
  hover_thrust: 0.5  # thrust_map linear: the hover thrust when the autopilot does not report one [-] [0.05, 0.95]; issue 7
limits:  # What the vehicle may be asked for (NOTES.md §8; the paper has no limits).
  tilt_max_deg: 89.0  # largest commanded tilt acos(cosφ·cosθ) [deg] [1.0, 89.0]; NOTES §8
  thrust_min: 0.0  # lowest MAVLink thrust sent in flight (0..1; Tc/2) [-] [0.0, 1.0]; Eq. 32
  thrust_max: 1.0  # highest MAVLink thrust sent (0..1; Tc/2) [-] (0.0, 1.0]; Eq. 32
controller:  # Which law and estimator fly the vehicle, and their parameters.
  rate_hz: 50.0  # control rate 1/h [Hz] [10.0, 500.0]; Section 4 (h = 0.02 s)
  law: madrc  # horizontal law [-] madrc | adrc | pp | dob_pp; Sections 3.3–3.4
  estimator: eso_predictor  # horizontal estimator [-] eso_predictor | eso | kalman; Section 3.1
  use_measured_attitude: true  # start Eq. 8's roll-out from the measured attitude η(k), not the model's [-] ; Eq. 8
  estimate_thrust_effectiveness: false  # scale the horizontal b = U1/m by the thrust shortfall the altitude ESO sees [-] ; ours; Eq. 10
  horizontal:  # The x–y channels: the paper's subject.
    td:  # Tracking differentiator, Eqs. 25–26.
      r0_m_s2: 2.5  # TD acceleration bound r0 (≤ reachable acceleration, Remark 2) [m/s²] (0.0, 50.0]; Eq. 26, Tables 1–2
    eso:  # Extended state observer, Eq. 13 (β's multiply e and fal directly, NOTES §2).
      beta1: 1.0  # position correction β1 [-] [0.0, 2.0]; Eq. 13, Tables 1–2
      beta2: 3.54  # velocity correction β2 [(m/s)/m^α1] [0.0, 100.0]; Eq. 13, Tables 1–2
      beta3: 8.75  # disturbance correction β3 [(m/s²)/m^α2] [0.0, 1000.0]; Eq. 13, Tables 1–2
      alpha1: 0.5  # fal exponent α1 of the velocity term [-] (0.0, 1.0]; Eq. 11
      alpha2: 0.25  # fal exponent α2 of the disturbance term [-] (0.0, 1.0]; Eq. 11
      delta_m: 0.04  # fal linear region δ (= 2h suggested) [m] (0.0, 1.0]; Eq. 13; Tables 1–2 'd'
    predictor:  # ESO/predictor roll-out, Eqs. 8, 9, 15 (horizon decided by measurement, NOTES §4).
      horizon_steps: 6  # H: the estimate used is x(k+H); 1 = plain ESO, N_L = Eq. 15, N_L+1 = delay count [control periods] [1, 30]; Eq. 15, NOTES §4
    madrc:  # The modified nonlinear PD, Eqs. 28–29 (+ our TD acceleration feed-forward).
      kp: 6.0  # position gain k_p [(m/s)/m^αp] [0.0, 50.0]; Eq. 29, Tables 1–2
      kv: 6.0  # velocity gain k_v [1/s] [0.0, 50.0]; Eq. 29, Tables 1–2
      alpha_p: 0.75  # fal exponent α_p [-] (0.0, 1.0]; Eq. 29, Tables 1–2
      delta_m: 0.1  # fal linear region δ of the position term [m] (0.0, 1.0]; Eq. 29; Tables 1–2 'δ'
      accel_feedforward: 0.0  # share of the TD's acceleration fst fed forward (0 = the paper's Eq. 29) [-] [0.0, 1.0]; ours; Eq. 26 gives fst
    adrc:  # Classic ADRC nonlinear PD, Eq. 27 (a baseline).
      kp: 1.2  # position gain k_p [(m/s²)/m^αp] [0.0, 50.0]; Eq. 27, Section 4
      kd: 5.1  # velocity gain k_d [(m/s²)/(m/s)^αd] [0.0, 50.0]; Eq. 27, Section 4
      alpha_p: 0.75  # fal exponent α_p [-] (0.0, 1.0]; Eq. 27, Table 1
      alpha_d: 1.0  # fal exponent α_d (≥ 1) [-] [1.0, 3.0]; Eq. 27, Table 1
      delta_m: 0.1  # fal linear region δ [m] (0.0, 1.0]; Eq. 27, Table 1
    pp:  # P-P and DOB-P-P, Eq. 31 (baselines, no TD).
      kcp: 2.5  # position gain k_cp [1/s] [0.0, 50.0]; Eq. 31, Tables 1–2
      kcd: 4.0  # velocity gain k_cd [1/s] [0.0, 50.0]; Eq. 31, Tables 1–2
      disturbance_bound_m_s2: 0.5  # bound on the DOB's |ŵ| per axis (M_w; reading of NOTES §3) [m/s²] [0.0, 20.0]; Tables 1–2 'M_w'
    kalman:  # The comparison Kalman filter, Eqs. 16–21 (standard deviations; Q, R are their squares).
      process_position_m: 0.001  # process noise on position per step (√Q) [m] (0.0, 10.0]; Eq. 18
      process_velocity_m_s: 0.004  # process noise on velocity per step (√Q) [m/s] (0.0, 10.0]; Eq. 18
      measurement_position_m: 0.005  # position measurement noise (√R) [m] (0.0, 10.0]; Eq. 19
      measurement_velocity_m_s: 0.35  # finite-difference velocity noise (√R) [m/s] (0.0, 100.0]; Eq. 19
  vertical:  # The altitude channel (NOTES §6): TD + ESO/predictor + cascaded PD on the thrust.
    td:  # Tracking differentiator, Eqs. 25–26.
      r0_m_s2: 2.0  # TD acceleration bound r0 (≤ reachable acceleration, Remark 2) [m/s²] (0.0, 50.0]; Eq. 26, Tables 1–2
    eso:  # Extended state observer, Eq. 13 (β's multiply e and fal directly, NOTES §2).
      beta1: 0.4436  # position correction β1 [-] [0.0, 2.0]; Eq. 13, Tables 1–2
      beta2: 0.6558  # velocity correction β2 [(m/s)/m^α1] [0.0, 100.0]; Eq. 13, Tables 1–2
      beta3: 0.7228  # disturbance correction β3 [(m/s²)/m^α2] [0.0, 1000.0]; Eq. 13, Tables 1–2
      alpha1: 0.5  # fal exponent α1 of the velocity term [-] (0.0, 1.0]; Eq. 11
      alpha2: 0.25  # fal exponent α2 of the disturbance term [-] (0.0, 1.0]; Eq. 11
      delta_m: 0.04  # fal linear region δ (= 2h suggested) [m] (0.0, 1.0]; Eq. 13; Tables 1–2 'd'
    predictor:  # ESO/predictor roll-out, Eqs. 8, 9, 15 (horizon decided by measurement, NOTES §4).
      horizon_steps: 2  # H: the estimate used is x(k+H); 1 = plain ESO, N_L = Eq. 15, N_L+1 = delay count [control periods] [1, 30]; Eq. 15, NOTES §4
    madrc:  # The modified nonlinear PD, Eqs. 28–29 (+ our TD acceleration feed-forward).
      kp: 2.0  # position gain k_p [(m/s)/m^αp] [0.0, 50.0]; Eq. 29, Tables 1–2
      kv: 5.0  # velocity gain k_v [1/s] [0.0, 50.0]; Eq. 29, Tables 1–2
      alpha_p: 1.0  # fal exponent α_p [-] (0.0, 1.0]; Eq. 29, Tables 1–2
      delta_m: 0.1  # fal linear region δ of the position term [m] (0.0, 1.0]; Eq. 29; Tables 1–2 'δ'
      accel_feedforward: 1.0  # share of the TD's acceleration fst fed forward (0 = the paper's Eq. 29) [-] [0.0, 1.0]; ours; Eq. 26 gives fst
simulation:  # The simulated vehicle of ``study`` (and the emulator's defaults): Section 4's noise.
  position_noise_m: 0.005  # position measurement noise amplitude [m] [0.0, 1.0]; Section 4
  attitude_noise_rad: 0.02  # noise amplitude on the attitude dynamics [rad] [0.0, 0.5]; Section 4
  noise_distribution: uniform  # uniform on ±amplitude, or gaussian with std = amplitude [-] uniform | gaussian; Section 4
  seed: 1  # noise seed (every controller sees the same noise) [-] [0, 2147483648]; -
  attitude_zero_drift_deg: [0.0, 0.0]  # (roll, pitch) offset of the thrust axis from the attitude the autopilot regulates, flown by the study's and tune's simulated vehicles [deg] [-10.0, 10.0]; Section 5.1
uncertainty:  # 1-σ confidence of the identified vehicle model (identify writes it; tune draws from it).
  attitude_time_constant_s: 0.0  # 1-σ of vehicle.attitude_time_constant_s [s] [0.0, 1.0]; Eq. 6; issue 8
  attitude_delay_s: 0.0  # 1-σ of vehicle.attitude_delay_s [s] [0.0, 1.0]; Eq. 6; issue 8
  thrust_scale: 0.0  # 1-σ of the thrust effectiveness (effective mass, hover thrust), relative [-] [0.0, 1.0]; Eq. 32; issue 8
  drag_per_s: 0.0  # 1-σ of vehicle.drag_per_s [1/s] [0.0, 5.0]; issue 8
service:  # The ground station itself (DESIGN.md: MAVLink behaviour).
  system_id: 255  # our MAVLink system id [-] [1, 255]; DESIGN.md
  component_id: 190  # our MAVLink component id [-] [1, 255]; DESIGN.md
  clock: realtime  # tick on a monotonic 50 Hz deadline, or on each fresh LOCAL_POSITION_NED (lockstep) [-] realtime | vehicle; -
  stream_hz: 50.0  # LOCAL_POSITION_NED and ATTITUDE rate asked of the vehicle [Hz] [1.0, 200.0]; DESIGN.md
  idle_stream_hz: 0.0  # LOCAL_POSITION_NED and ATTITUDE rate asked while no flight of ours is under way (the vehicle idle, foreign or released; a take-off asks for stream_hz first): a fleet's vehicles on the ground cost their datagrams; 0: stream_hz always [Hz] [0.0, 200.0]; docs/fleet.md
  control_socket: ""  # control socket path; empty: $RUNTIME_DIRECTORY/control.sock, else /run/madrc-offboard/control.sock [-] ; -
  control_group: ""  # group (name or number) whose members may command the vehicles over the control socket, besides root and the daemon's user (status: anyone who can open it); empty: the daemon's own primary group (the unit's Group=) [-] ; -
  log_dir: ""  # flight log directory; empty: $STATE_DIRECTORY/flights, else ./flights [-] ; -
  workers: 0  # worker processes the vehicles are shared among; 0: one per core (never more than vehicles; one: all in the daemon's own process) [-] [0, 64]; -
  tick_budget: 0.7  # share of one core a worker may spend on its vehicles; a take-off past it is refused [-] [0.05, 1.0]; -
  tick_late_ms: 5.0  # a tick this late after its sample or deadline counts as late [ms] [0.5, 20.0]; -
  realtime_priority: 0  # SCHED_RR priority (1-99) taken by each process that flies vehicles (needs CAP_SYS_NICE or LimitRTPRIO=; refused: said, and flown as started); 0: the scheduling it was started with [-] [0, 99]; docs/fleet.md
  cpu_latency_us: -1  # the CPUs' wake-up latency the daemon asks of the kernel while it runs (PM QoS, /dev/cpu_dma_latency: root, or its group's write access; refused: said, and flown as the machine idles): 0 keeps idle CPUs polling, out of the halt and sleep states a sample would wake them from; -1: not asked [µs] [-1, 100000]; docs/fleet.md
vehicles:  # a list; One vehicle the service flies.
  - name: vehicle1  # its name in status, logs and control commands [-] ; -
    connect: udpin:127.0.0.1:14540  # pymavlink connection string (PX4 SITL's offboard port) [-] ; DESIGN.md
    autopilot: auto  # px4, ardupilot, or auto: from the HEARTBEAT's autopilot field [-] auto | px4 | ardupilot; DESIGN.md
    system_id: 0  # the vehicle's system id; 0: the first autopilot heard on the link [-] [0, 255]; -
    component_id: 0  # the autopilot's component id; 0: the one that sent the first autopilot HEARTBEAT [-] [0, 255]; MAVLink
    signing_key: ""  # MAVLink 2 signing key file (64 hex characters, mode 0600; madrc-offboard keys new makes one); empty: no key, nothing signed [-] ; MAVLink signing
security:  # Who may talk to the vehicle (issue 10).
  signing: optional  # MAVLink 2 signing with a vehicle's signing_key: required = every message out signed, unsigned or badly signed ones in refused and counted; optional = signed out, unsigned in accepted and counted, badly signed refused; off = the key is not used [-] off | optional | required; MAVLink signing
flight:  # How a flight is begun and ended.
  prestream_s: 1.5  # setpoints streamed before OFFBOARD (PX4 wants more than 1 s) [s] [0.0, 10.0]; DESIGN.md
  command_timeout_s: 1.0  # wait for a COMMAND_ACK (or the heartbeat showing the change) [s] [0.05, 30.0]; -
  command_retries: 3  # resends of a command before the flight is refused [-] [0, 20]; -
  spool_up_s: 1.0  # thrust ramp from idle to hover before the climb [s] [0.0, 10.0]; -
  takeoff_speed_m_s: 0.5  # climb speed of the take-off [m/s] [0.05, 5.0]; -
  land_speed_m_s: 0.5  # descent speed of the landing [m/s] [0.05, 3.0]; -
  touchdown_s: 0.5  # on the ground this long before disarming [s] [0.0, 10.0]; -
  idle_ramp_s: 0.2  # after touchdown: thrust ramp down to the autopilot's idle [s] [0.0, 5.0]; issue 7
  land_detect_s: 4.0  # after the idle ramp: wait this long for the autopilot's land detector before disarming (ArduPilot: at most 1.5 s — its detector agrees by then in GUIDED_NOGPS, or never) [s] [0.0, 30.0]; issue 7
  ready_timeout_s: 120.0  # take-off: wait this long for the autopilot to be ready to arm (estimator, pre-arm checks) [s] [1.0, 600.0]; issue 7
  yaw_rate_deg_s: 45.0  # fastest heading change asked [deg/s] [1.0, 360.0]; -
safety:  # What the service does when things go wrong.
  stale_position_s: 0.3  # no fresh position this long: hold level at hover thrust [s] [0.02, 10.0]; issue 4
  stale_land_s: 2.0  # still no position after this long: the autopilot lands it [s] [0.1, 60.0]; issue 4
  attitude_stale_s: 0.2  # ATTITUDE older than this behind the position (vehicle time): the model's attitude is used [s] [0.02, 10.0]; issue 11
  max_speed_m_s: 20.0  # a position sample implying more than this is refused as implausible [m/s] [1.0, 200.0]; -
  geofence_min_ned_m: [-50.0, -50.0, -30.0]  # geofence box, lower corner, local NED [m] [-100000.0, 100000.0]; -
  geofence_max_ned_m: [50.0, 50.0, 10.0]  # geofence box, upper corner, local NED [m] [-100000.0, 100000.0]; -
  ceiling_m: 20.0  # highest altitude above the take-off point [m] [0.5, 1000.0]; -
  link_lost_s: 3.0  # no HEARTBEAT this long: the link is lost [s] [0.5, 60.0]; -
  shutdown_s: 60.0  # SIGTERM: bound on landing before the service exits regardless [s] [1.0, 600.0]; -
  oscillation_window_s: 4.0  # oscillation guard: window of the commanded tilt's RMS and of its reversals [s] [0.5, 60.0]; issue 8
  oscillation_tilt_rms_deg: 8.0  # oscillation guard: the commanded tilt's RMS about its running mean must exceed this [deg] [0.5, 90.0]; issue 8
  oscillation_band_deg: 10.0  # oscillation guard: a reversal counts once the tilt swings past ±this about its mean [deg] [0.5, 90.0]; issue 8
  oscillation_reversals: 5  # oscillation guard: reversals on one axis within the window that, with the RMS, trip it [-] [2, 1000]; issue 8
  oscillation_hold_s: 3.0  # oscillation guard: after the trip, hold on the conservative gains this long, then land [s] [0.0, 60.0]; issue 8
  orphan: land  # a vehicle armed in our mode that we do not fly (our last run died; released on a lost link, its hand-over lost): tell its autopilot to land it, or leave it (another program flies it) [-] land | leave; -
