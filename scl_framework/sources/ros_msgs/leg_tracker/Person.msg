# One person tracked from laser legs (leg_tracker).
geometry_msgs/Pose pose
uint32 id
