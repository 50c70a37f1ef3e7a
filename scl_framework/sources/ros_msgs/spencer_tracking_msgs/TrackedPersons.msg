# Tracked persons of one tracker cycle (spencer_people_tracking).
std_msgs/Header header
spencer_tracking_msgs/TrackedPerson[] tracks
