# Statistics of a robot's consensus node, published after every completed or failed round.
std_msgs/Header header          # stamp: sim time
uint32 robot                    # robot index
uint32 round                    # last completed round id (count)
uint32 irls_iteration           # distributed-IRLS outer iteration (count)
uint32[] contributors           # robots in the last round
uint32[] skipped                # robots skipped in the last round
uint64 rounds_completed         # (count)
uint64 messages_sent            # (count)
uint64 messages_received        # (count)
uint64 bytes_sent               # (bytes)
uint64 bytes_received           # (bytes)
uint64 retransmissions          # (count)
uint64 duplicates               # (count)
uint64 rejected                 # messages rejected by validation, all kinds (count)
string[] rejected_kinds         # kinds of rejection seen, parallel to rejected_counts
uint64[] rejected_counts        # (count)
float64 round_wall_time         # wall-clock duration of the last round (s)
