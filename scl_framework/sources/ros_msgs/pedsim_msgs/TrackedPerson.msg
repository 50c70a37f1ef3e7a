# One tracked person (pedsim_ros).
uint64 track_id
bool is_occluded
bool is_matched
uint64 detection_id
duration age
geometry_msgs/PoseWithCovariance pose
geometry_msgs/TwistWithCovariance twist
