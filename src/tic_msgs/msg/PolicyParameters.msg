# Parameters theta of a policy u_p = pi(x; theta), flattened (see tic_pilco.policies).
string TYPE_LINEAR="linear"    # u = A x + b (paper eq. 4), theta = [A row-major, b]
string TYPE_RBF="rbf"          # RBF network, theta = [centres, log lengthscales, weights]
string TYPE_RANDOM="random"    # uniform random actions in the bounds (the first rollout of a trial)
string TYPE_SCHEDULE="schedule"  # open-loop commands, step k gets row k: theta = [horizon x action_dim row-major]

string policy_type
string[] state_names         # e.g. ["yaw", "f_thumb", "f_index", "f_middle"]
uint32 state_dim
uint32 action_dim
float64[] theta
float64[] action_lower       # [1] saturation bounds of the policy output (sine squashing)
float64[] action_upper       # [1]
float64[] state_offset       # state normalisation applied before the policy: (x - offset) / scale
float64[] state_scale
uint32 seed                  # seed for TYPE_RANDOM
