# An agent's return distribution at one state: the quantile estimates of every action and the
# action taken. Published at the sim time of the state it is for, beside that state's /qrkit/step.
std_msgs/Header header
uint32 step          # the state the estimate is for (the /qrkit/step message with this step)
uint32 actions
uint32 quantiles
float32[] taus       # quantile midpoints τ̂_i = (2i+1)/2N, length `quantiles`
float32[] values     # Z(s, a, τ̂_i), row-major (action, quantile): length actions*quantiles
int32 chosen         # the action taken at this state
