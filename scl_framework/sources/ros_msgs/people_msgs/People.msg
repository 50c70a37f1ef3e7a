# People seen at one time (ROS people stack).
std_msgs/Header header
people_msgs/Person[] people
