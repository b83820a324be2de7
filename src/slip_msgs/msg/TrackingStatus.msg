# Controller tracking status, one per control period.
# Layout: with frame_id "map" every field falls on its CDR alignment and the one string is last,
# so the serialised message has no padding bytes (those are not zeroed by the middleware): two
# runs with one seed give byte-identical streams.
std_msgs/Header header          # stamp: sim time; frame_id: "map"
uint32 robot                    # robot index
uint32 lap                      # current lap of the reference, starting at 1 (count)
float64 lap_fraction            # progress in the current lap, 0..1
float64 x_desired               # reference position (m, map frame)
float64 y_desired               # (m)
float64 theta_desired           # reference heading (rad)
float64 v_desired               # reference forward speed (m/s)
float64 omega_desired           # reference yaw rate (rad/s)
float64 error_x                 # x - x_d from the measured pose (m, eq. 3)
float64 error_y                 # y - y_d (m)
float64 error_xy                # |(e_x, e_y)| (m, eq. 6)
float64 error_theta             # wrapped theta - theta_d (rad)
float64 beta_l_compensation     # predicted beta_l used in eq. 19 (m/s)
float64 beta_r_compensation     # predicted beta_r used in eq. 19 (m/s)
float64 alpha_compensation      # predicted alpha used in eq. 8-9 (rad)
float64 alpha_rate_compensation # predicted d(alpha)/dt used in eq. 9 (rad/s)
float64 wheel_l_command         # commanded left sprocket speed (rad/s)
float64 wheel_r_command         # commanded right sprocket speed (rad/s)
uint32 model_round              # consensus round of the slip model in use, 0 = none (count)
string strategy                 # compensation strategy: "none", "exponential", "irls"
