# The seed's experiment (five MAXXII robots, the 17-point loop of 50 s, Table I noise, 5 laps) on a
# smooth friction field instead of the Table II patches (the same range of mu along the loop): a map
# no one tuned the estimators on.   ./scripts/fleet.py --config smooth_field --strategy irls_position
robots: 5
seed: 13
laps: 5
strategy: irls            # none | exponential | irls | irls_position
control_period: 0.02      # s, lockstep step (controller rate 50 Hz, physics sub-stepped inside)
physics_dt: 0.01          # s
realtime: false           # true: pace the clock to the wall clock instead of lockstep
key_file: ""              # fleet key file ('' = $SLIP_FLEET_KEY, or one made for the run on one host)
world:
  step_timeout: null      # wall s a silent node may take before the world goes on without it
                          # (null: estimator.update_timeout + 15)
trajectory:
  lap_time: 50.0          # s, t_tot
  ramp_time: 5.0          # s, start-up ramp from rest
  exact_omega_dot: true   # feedforward d(omega_d)/dt from the spline (the seed's eq. 26 sets it to 0)
  via_points: [[-4, 1], [-3.5, -0.7], [-3, -3], [-1.5, -3.5], [-0.3, -4], [1, -3.5], [2.5, -4],
               [3.5, -2.5], [4, -1], [3.5, 0.5], [4, 2], [3.5, 3.5], [2, 4], [0, 3], [-1.5, 2.5],
               [-2.5, 3], [-3.5, 2.5]]
  start_gap: [5.0, 10.0]  # s, seeded gaps between the robots' start points on the loop
terrain:                  # a smooth friction field, no patches (slip_domain.friction_field):
  kind: gaussian_bumps    # mu = base + sum a exp(-|p - c|^2 / (2 s^2)), along the loop 0.085-0.152
  extent: [-4.5, -4.5, 4.5, 4.5]   # x_min, y_min, x_max, y_max: what the robots are told
  base: 0.105
  bumps: [[-3.0, 2.5, 1.6, 0.045], [3.5, 0.0, 1.5, -0.022], [0.5, -3.8, 1.8, 0.035],
          [-3.8, -1.5, 1.3, -0.02], [2.5, 3.8, 1.4, 0.025], [-1.0, 0.5, 2.0, 0.01]]   # x, y, sigma, a
noise:                    # Table I (position and yaw are not in Table I: RTK/IMU-grade defaults)
  enabled: true
  encoder_sigma: 0.01
  gps_velocity_sigma: 0.02
  gyro_sigma: 0.01
  gps_position_sigma: 0.002
  yaw_sigma: 0.001
controller:
  k_p: 10.0
  k_theta: 1.0
  exponential_constants: loop   # strategy exponential: loop (identified at this loop's speed and
                                # turning radii) | seed (docs/model.md section 8: 0.2 m/s, R 0.1-0.6 m) | a YAML path
estimator:
  feature_set: full       # full (bivariate cubic with cross terms) | seed (Algorithm 1's set)
  degree: 3
  consensus_mode: distributed_irls   # distributed_irls | one_shot (seed)
  local_mode: robust      # local fit of one_shot: robust | seed | ols
  irls_rounds: 8
  first_update_laps: 1.0  # first fit at the end of lap 1 (seed)
  update_laps: 0.5        # then every half lap (seed)
  update_timeout: 20.0    # wall s
  max_samples_per_patch: 5000   # per robot and patch (bounded memory; the most recent are kept)
consensus:
  ack_timeout: 0.5        # wall s before a ring message is re-sent
  max_retries: 3
  round_timeout: 10.0     # wall s
  fault_drop: 0.0         # fault injection: fraction of ring messages dropped
  fault_duplicate: 0.0    # fraction of ring messages sent twice
