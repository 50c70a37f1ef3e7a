# Objects of one ZED camera frame (zed-ros2-interfaces).
std_msgs/Header header
zed_msgs/Object[] objects
