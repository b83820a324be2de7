# The global (or local) per-patch slip map that controllers use for compensation.
std_msgs/Header header          # stamp: sim time at which the model became available
uint32 robot                    # robot whose consensus node produced it
uint32 round                    # consensus round id (count)
uint32 update                   # estimator update (fit_index) the contributions belong to (count)
uint32 irls_iteration           # distributed-IRLS outer iterations behind it (count)
bool converged                  # the update's rounds end with this model: its round moved every patch's
                                # fit by at most consensus.convergence_tolerance (a model of the update's
                                # last round, estimator.irls_rounds, ends it too, marked or not)
string feature_set              # feature map name, e.g. "seed" or "full"
uint32 degree                   # polynomial degree
float64[2] input_offset         # feature scaling offsets for (wheel_l, wheel_r) (rad/s)
float64[2] input_scale          # feature scaling divisors for (wheel_l, wheel_r) (rad/s)
uint32[] contributors           # robots whose information is in this model
uint32[] skipped                # robots skipped in this round (dead or not answering)
PatchModel[] patches
string spatial_map              # as LocalInformation.spatial_map; non-empty: patches holds one
                                # model (patch 0) of the whole map over (wheel speeds, x, y)
string instantaneous_map        # InstantaneousFeatureMap JSON (slip_estimator.instantaneous) of the
                                # model of the instantaneous slip solved beside the map (the map's features
                                # and the wheel-speed history terms); empty = none
float64[] instantaneous_coefficients  # its theta, 3 * (P + 2 * len(history_taus)) entries, block order beta_l,
                                      # beta_r, alpha; wheel inputs clipped to patches[0]'s input range
string mac                      # HMAC-SHA256 (hex) of this message with mac empty, under the fleet key
                                # (slip_common.message_auth); empty = unsigned
