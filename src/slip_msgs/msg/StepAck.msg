# Lockstep handshake: a node reports that it has finished the work of one simulation step.
builtin_interfaces/Time stamp   # the sim time of the step it finished (the /clock value it answered)
uint32 robot                    # robot index
string node                     # node kind: "simulator", "controller", "estimator", "consensus"
uint32 model_round              # controller: consensus round of the model in use (count)
bool busy                       # estimator/consensus: an update is in progress, hold the clock
