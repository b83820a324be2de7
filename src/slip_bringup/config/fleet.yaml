# The seed's experiment (report sections IV-V): five MAXXII robots, the 17-point loop of 50 s,
# the Table II friction map, Table I sensor noise, IRLS compensation, 5 laps.
# Every key can be overridden on the command line of scripts/fleet.py: --set estimator.irls_rounds=4.
# GENERATED from the nodes' parameter declarations by `python -m slip_bringup.config_schema --write`:
# to change a default, change its declaration (docs/parameters.md lists where each one lives).

# Number of robots in the fleet (count)
robots: 5
# Seed of the run: sensor noise, start points, fault injection
seed: 13
# Laps to drive (-)
laps: 5.0
# Slip compensation: none, exponential, irls, irls_position, replay
strategy: irls
# Lockstep step = control period; the controller runs at its inverse (s)
control_period: 0.02
# Physics sub-step inside a control period (s)
physics_dt: 0.01
# Pace the clock to the wall clock instead of lockstep (the simulator integrates on every clock tick
# with the latest command)
realtime: false
# File holding the fleet key that signs ring tokens, models and estimates ('' = $SLIP_FLEET_KEY; a
# fleet on one host makes one for each run)
key_file: ''
# Run without a fleet key: anything on the ROS domain can forge ring tokens, models and estimates
# (every node says so at start)
insecure: false

world:
  # Sim seconds per wall second when realtime (-)
  realtime_factor: 1.0
  # Sim seconds between /clock messages, a multiple of control_period (every step goes out on
  # /lockstep/tick); 0 = every step (s)
  clock_period: 0.1
  # Wall seconds to wait for every node's READY before starting anyway (s)
  start_timeout: 120.0
  # Wall seconds a silent node may take before the world goes on without it; null =
  # estimator.update_timeout + 15 (s)
  step_timeout: null

trajectory:
  # Time for one lap of the loop, t_tot (s)
  lap_time: 50.0
  # Start-up ramp from rest (s)
  ramp_time: 5.0
  # [seed reproduction] Feedforward d(omega_d)/dt from the spline instead of the seed's omega_dot =
  # 0 (eq. 26)
  exact_omega_dot: true
  # Via points of the closed loop, [x, y] each, first not repeated (m)
  via_points: [[-4.0, 1.0], [-3.5, -0.7], [-3.0, -3.0], [-1.5, -3.5], [-0.3, -4.0], [1.0, -3.5],
               [2.5, -4.0], [3.5, -2.5], [4.0, -1.0], [3.5, 0.5], [4.0, 2.0], [3.5, 3.5],
               [2.0, 4.0], [0.0, 3.0], [-1.5, 2.5], [-2.5, 3.0], [-3.5, 2.5]]
  # Seeded gaps between the robots' start points on the loop: [min, max] (s), or auto = the seed's
  # [5, 10] while the robots fit the lap, else scaled to fit
  start_gap: auto

terrain:
  # patches (the seed's map: origin, patch_size, friction), gaussian_bumps (extent, base, bumps) or
  # bilinear_grid (origin, spacing, friction per node): slip_domain.friction_field
  kind: patches
  # South-west corner (x_min, y_min) of the patch grid (or of the bilinear grid's nodes) in the map
  # frame (m)
  origin: [-4.5, -4.5]
  # Side of a square patch (m)
  patch_size: 3.0
  # Friction coefficient per patch (or per bilinear_grid node), row 0 = southmost band, column 0 =
  # westmost (seed Table II) (-)
  friction: [[0.1, 0.13349, 0.1], [0.09041, 0.1, 0.09041], [0.13349, 0.13349, 0.1568]]
  # gaussian_bumps: [x_min, y_min, x_max, y_max], what the robots are told (m)
  extent: null
  # gaussian_bumps: friction away from the bumps (-)
  base: null
  # gaussian_bumps: [x (m), y (m), sigma (m), amplitude (-)] per bump
  bumps: null
  # bilinear_grid: node spacing (m)
  spacing: null

vehicle:
  # Vehicle mass (kg)
  mass: 61.05
  # Track spacing B, centre to centre (m)
  track_spacing: 0.606
  # Sprocket radius r (m)
  sprocket_radius: 0.0856
  # First-order lag of the sprocket speed, 0 = ideal motors (s)
  motor_time_constant: 0.0

noise:
  # Add the Gaussian sensor noise (false: sensors report the truth)
  enabled: true
  # Encoder noise sigma (rad/s, seed Table I)
  encoder_sigma: 0.01
  # GPS velocity noise sigma per axis (m/s, seed Table I)
  gps_velocity_sigma: 0.02
  # Gyro yaw-rate noise sigma (rad/s, seed Table I)
  gyro_sigma: 0.01
  # GPS position noise sigma per axis (m; not in Table I: an RTK-grade default)
  gps_position_sigma: 0.002
  # IMU yaw noise sigma (rad; not in Table I: an IMU-grade default)
  yaw_sigma: 0.001

controller:
  # Position gain k_p of seed eq. 9 (1/s)
  k_p: 10.0
  # Heading gain k_theta of seed eq. 9 (1/s)
  k_theta: 1.0
  # Sensor messages stamped more than this before the clock are stale (replays, very late
  # deliveries) and rejected (s, sim time)
  max_sensor_age: 1.0
  # Learned models: evaluate beta_l, beta_r at the wheel speeds the compensated command will turn, w
  # = w_ff + beta(w)/r (two fixed-point steps), instead of at the feedforward speeds w_ff of seed
  # eq. 19; alpha stays at w_ff. Lowers the position and course error, raises the body-heading error
  # (docs/research/compensated_inputs.md)
  beta_at_commanded_speeds: false
  # Learned models: evaluate alpha and its rate at the wheel speeds the compensated command will
  # turn (as beta_at_commanded_speeds does beta_l, beta_r; both true: all three slips there). Lowers
  # the position error further, raises the body-heading error (docs/research/compensated_inputs.md)
  alpha_at_commanded_speeds: false
  # [seed reproduction] Learned models: judge each model when the next one arrives, by this robot's
  # mean position error over the stretch of loop it drove against the same stretch a lap earlier;
  # one worse by more than model_guard_tolerance sends the robot back to the earlier model, which it
  # keeps (slip_controller.model_guard); false adopts every newer model, as the seed
  keep_better_model: true
  # How much worse a model may track than the one a lap earlier before keep_better_model goes back
  # (fraction of the earlier mean position error)
  model_guard_tolerance: 0.03
  # Exponential-model constants per friction (strategy exponential): a shipped table (loop:
  # identified at the loop's speed and turning radii; seed: docs/model.md 8's protocol) or a YAML
  # path
  exponential_constants: loop
  # Strategy replay: the .npz of true slip per step to feed forward (slip_controller.replay;
  # export_replay of slip_offline writes one)
  replay_file: ''

estimator:
  # [seed reproduction] Regressors: full (bivariate polynomial with cross terms) or seed (Algorithm
  # 1's set)
  feature_set: full
  # Polynomial degree of the features
  degree: 3
  # Valid wheel-speed range; also fixes the feature scaling (rad/s)
  wheel_range: [0.0, 11.0]
  # [seed reproduction] distributed_irls (pooled robust fit over the ring) or one_shot (seed:
  # average of local fits)
  consensus_mode: distributed_irls
  # [seed reproduction] Local fit of one_shot: robust, seed (Algorithm 1) or ols
  local_mode: robust
  # [seed reproduction] Algorithm 1 iterations in local_mode seed
  seed_iterations: 1
  # Most ring rounds (reweightings) per update in distributed_irls (fewer once the fit converges:
  # consensus.convergence_tolerance)
  irls_rounds: 8
  # Samples kept per robot and patch (bounded memory)
  max_samples_per_patch: 5000
  # Which samples a full patch keeps: recent or reservoir
  buffer_policy: recent
  # Sensor messages stamped more than this before the clock are stale (replays, very late
  # deliveries) and rejected (s, sim time)
  max_sensor_age: 1.0
  # Samples before this sim time since start are start-up transients (s)
  warmup_time: 5.0
  # Samples whose wheel speeds change faster are kicks, not driving (rad/s^2; above the feedback's
  # own jitter, slip_map rule 5)
  max_wheel_accel: 100.0
  # Condition-number bound of a patch's scaled F blocks (-)
  max_condition: 10000000000.0
  # Updates after which the model is held: later instants fit nothing and the controller keeps the
  # last update's model, samples are still filed; 0 = no limit (count)
  max_updates: 0
  # Wall seconds an update may take before the clock is released (s)
  update_timeout: 20.0
  # position: the map's square extent x_min, y_min, x_max, y_max; all 0 = the terrain's extent (m)
  map_extent: [0.0, 0.0, 0.0, 0.0]
  # position: spline intervals along x over the extent (count)
  spatial_nx: 6
  # position: spline intervals along y (count)
  spatial_ny: 6
  # position: B-spline degree of the spatial basis (1 = hats)
  spatial_degree: 1
  # position: wheel terms whose coefficients vary in space: none, linear (1, zl, zr), quadratic or
  # all
  modulated_terms: linear
  # position: lambda of the second-difference penalty, added once at the solve (-)
  smoothing: 1.0
  # position: growth of that lambda per sample in the summed information, so the prior keeps its
  # share of the fit as samples accumulate (-)
  smoothing_per_sample: 0.0003
  # position: ridge on the spatial coefficients (-)
  ridge: 1.0e-06
  # position: also learn a model of the instantaneous slip, the map's features plus the wheel-speed
  # history terms, from the same sums and robust weights (the map and the control stay as without
  # it; the information grows by 2 columns per time constant)
  instantaneous_model: false
  # position: time constants of the history terms, each side's wheel speed minus its exponential
  # average (s)
  history_taus: [0.05, 0.1, 0.25, 0.5, 1.0, 2.0]
  # position: samples kept per robot over the whole map (9 patches x 5000)
  max_samples: 45000
  # First fit at the end of this lap (seed: 1) (laps)
  first_update_laps: 1.0
  # Then a fit every this many laps (seed: 0.5) (laps)
  update_laps: 0.5

consensus:
  # Wall seconds before an unacknowledged ring message is re-sent (s)
  ack_timeout: 0.5
  # Re-sends before a silent peer is skipped (count)
  max_retries: 3
  # Wall seconds before the leader restarts a round (s)
  round_timeout: 10.0
  # Wall seconds between heartbeat rounds started by the leader (s)
  round_period: 2.0
  # Wall seconds a robot keeps a ring token for the estimate its estimator is computing before
  # passing it on without (s)
  hold_timeout: 2.0
  # Wall seconds before the leader runs again a round it did not conclude (robots missing, not yet
  # taken as dead) (s)
  resync_delay: 0.05
  # Wall seconds after which a round missing some robots is accepted (they are taken as dead) (s)
  partial_after: 3.0
  # Wall seconds between protocol timer ticks (s)
  tick_period: 0.05
  # Largest token accepted (bytes)
  max_token_bytes: 4194304
  # [seed reproduction] Ridge of the per-patch solve, relative to the diagonal of the summed
  # information: a patch crossed along one path gets no model that swings wide off it; 0 solves F
  # theta = a as the seed (-)
  patch_ridge: 1.0e-06
  # [seed reproduction] An update's IRLS rounds end after the first robust round that moved every
  # patch's prediction by at most this fraction of its residual scale (RMS over the round's weighted
  # samples; at most estimator.irls_rounds rounds); 0 runs every round as the seed (-)
  convergence_tolerance: 0.01
  # [testing] Fault injection: fraction of outgoing ring messages dropped (-)
  fault_drop: 0.0
  # [testing] Fault injection: fraction of outgoing ring messages sent twice (-)
  fault_duplicate: 0.0
  # [testing] Fault injection: block for good in the node's shutdown, holding Python's interpreter
  # lock as a C++ destructor that never returns would (the stop watchdog then ends the process)
  fault_hang_on_shutdown: false

recorder:
  # Start a new MCAP file every this much bag (sim) time; 0 = one file (s)
  split_duration: 120.0
  # Wall time between flushes of the open file to disk; bounds what a SIGKILL loses (s)
  flush_period: 1.0
  # MCAP chunk compression: zstd, lz4 or none
  compression: zstd
  # Bag stamps: header = header stamp of Header-first messages, else the sim clock at receipt;
  # receive = sim clock at receipt for all
  stamps: header
  # Messages taken from one subscription per wake-up before the others get their turn (count)
  max_batch: 1000
  # Queue depth of subscriptions to reliable topics (count)
  reliable_depth: 10000
  # Queue depth of subscriptions to best-effort sensor topics (count)
  best_effort_depth: 1000
  # On SIGINT/SIGTERM, stop once no message came for this long (s)
  drain_quiet: 1.0
  # On SIGINT/SIGTERM, stop after at most this long (s)
  drain_timeout: 4.0
  # Wall time between progress log lines, 0 = none (s)
  stats_period: 10.0
