# One 3-D detection (ROS 2 vision_msgs); id is the tracking id.
std_msgs/Header header
vision_msgs/ObjectHypothesisWithPose[] results
vision_msgs/BoundingBox3D bbox
string id
