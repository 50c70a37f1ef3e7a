# Objects of one perception cycle (astuff derived_object_msgs).
std_msgs/Header header
derived_object_msgs/Object[] objects
