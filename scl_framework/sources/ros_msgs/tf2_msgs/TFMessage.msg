# The transforms of /tf and /tf_static (tf2_msgs; not in the ROS 1 Noetic store of rosbags).
geometry_msgs/TransformStamped[] transforms
