# People tracked from laser legs (leg_tracker).
std_msgs/Header header
leg_tracker/Person[] people
