# A fitted slip model for one terrain patch: slips as polynomials in the wheel speeds.
int32 patch                     # terrain patch index
bool valid                      # false: no usable fit yet (under-determined or ill-conditioned)
uint32 num_samples              # samples behind the fit, over all contributing robots (count)
uint32 num_features             # p, features per output (count)
float64[] coefficients          # theta, 3 * p entries, block order beta_l, beta_r, alpha
float64[2] input_min            # lower clip of (wheel_l, wheel_r) seen in the data (rad/s)
float64[2] input_max            # upper clip of (wheel_l, wheel_r) seen in the data (rad/s)
float64 condition_number        # condition number of the scaled information blocks (worst of 3)
float64[3] residual_scale       # agreed robust residual scale per output for the next reweighting
                                # (m/s, m/s, rad); 0 when not yet known
