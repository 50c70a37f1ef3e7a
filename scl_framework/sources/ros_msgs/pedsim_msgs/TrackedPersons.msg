# Tracked persons of one tracker cycle (pedsim_ros).
std_msgs/Header header
pedsim_msgs/TrackedPerson[] tracks
