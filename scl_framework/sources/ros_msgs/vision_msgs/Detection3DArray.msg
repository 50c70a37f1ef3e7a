# 3-D detections of one cycle (ROS 2 vision_msgs).
std_msgs/Header header
vision_msgs/Detection3D[] detections
