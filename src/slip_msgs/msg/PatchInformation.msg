# Normal equations (information form) of one patch's weighted least-squares slip fit.
# Three outputs (beta_l, beta_r, alpha) share the feature matrix X (N x p) but have their own
# weights, so F = blockdiag(F_beta_l, F_beta_r, F_alpha) with symmetric p x p blocks.
int32 patch                     # terrain patch index
uint32 num_samples              # N, samples behind this information (count)
uint32 num_features             # p, features per output (count)
float64[] information_upper     # upper triangles of the 3 blocks, row-major, 3 * p(p+1)/2 entries (units of features^2)
float64[] information_vector    # a = X' W y, 3 * p entries, block order beta_l, beta_r, alpha
float64[4] input_range          # wheel speeds seen: wheel_l min, max, wheel_r min, max (rad/s)
uint32[] residual_histogram     # distributed IRLS: counts of |residual| per output over the fixed bins
                                # of slip_estimator.fleet_irls (3 * NUM_BINS, empty in round 0)
