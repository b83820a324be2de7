# A robot's local information for every patch it has data for; input to the consensus.
std_msgs/Header header          # stamp: sim time of the fit
uint32 robot                    # robot index (namespace /robot_<robot>)
uint32 fit_index                # increments with every local fit of this robot (count)
uint32 irls_iteration           # distributed-IRLS outer iteration this information belongs to (0 = first)
string feature_set              # feature map name, e.g. "seed" or "full"
uint32 degree                   # polynomial degree of the feature map
float64[2] input_offset         # feature scaling offsets for (wheel_l, wheel_r) (rad/s)
float64[2] input_scale          # feature scaling divisors for (wheel_l, wheel_r) (rad/s)
PatchInformation[] patches
string spatial_map              # position-aware map: PositionFeatureMap JSON (slip_estimator.position_map;
                                # the wheel part repeats the fields above); empty = one model per patch
string mac                      # HMAC-SHA256 (hex) of this message with mac empty, under the fleet key
                                # (slip_common.message_auth); empty = unsigned
