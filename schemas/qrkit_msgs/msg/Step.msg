# One qrkit env step: what the agent did and got. Published at the sim time of the state it
# leads to; step 0 is the state after reset (action -1, all rewards 0).
std_msgs/Header header
uint32 episode
uint32 step
int32 action
float64 reward
float64 reward_obstacle
float64 reward_progress
float64 reward_smoothness
float64 reward_goal
float64 reward_collision
bool terminated
bool truncated
string outcome
float32 goal_distance
float32 goal_angle
float64 path_length
