# Lockstep handshake between the nodes and the world (topic /lockstep/ack).
uint8 READY=0                   # the node is up and matched with its peers; repeated until the first step
uint8 STEP=1                    # the node finished its work for the step at `stamp`
uint8 MODEL=2                   # a controller adopted the slip model of consensus round `model_round`
uint8 kind
builtin_interfaces/Time stamp   # sim time of the step the ack refers to
uint32 robot                    # robot index
string node                     # node kind: "simulator", "controller", "estimator", "consensus", "recorder"
uint32 model_round              # MODEL: consensus round of the adopted model (count)
