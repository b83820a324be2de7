# One slip sample computed from the sensors (seed eq. 11-16), filed under a terrain patch.
std_msgs/Header header          # stamp: sim time of the aligned sensor readings; frame_id: robot base frame
float64 wheel_l                 # left sprocket speed from the encoder (rad/s)
float64 wheel_r                 # right sprocket speed from the encoder (rad/s)
float64 beta_l                  # left longitudinal slip, encoder minus track velocity (m/s, eq. 15)
float64 beta_r                  # right longitudinal slip (m/s, eq. 15)
float64 alpha                   # side-slip angle atan2(v_b_y, v_b_x) (rad, eq. 16)
int32 patch                     # terrain patch index (row * cols + col), -1 if unknown
bool accepted                   # false when the estimator rejected the sample (see reject_reason)
string reject_reason            # empty when accepted, else e.g. "non_finite", "wheel_range", "transient"
