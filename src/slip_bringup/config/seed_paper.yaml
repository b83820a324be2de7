# The seed report's own methods on its experiment ("Distributed Robot Perception", Bussola and
# Zilio): the fleet defaults (src/slip_bringup/config/fleet.yaml) with the switches of the
# "seed reproduction" group set to what the report did. Keys left out keep their defaults.
#   ./scripts/fleet.py --config seed_paper
estimator:
  feature_set: seed          # the seed's 7 regressors (docs/model.md section 9)
  consensus_mode: one_shot   # one average of the robots' local fits per update
  local_mode: seed           # Algorithm 1: weights 1 / |r + 1e-10|
  seed_iterations: 1
consensus:
  patch_ridge: 0.0           # the pooled information solved as it is (Algorithm 1 line 27)
controller:
  keep_better_model: false   # every newer model adopted
trajectory:
  exact_omega_dot: false     # the seed's eq. 26 feeds d(omega_d)/dt = 0 forward
