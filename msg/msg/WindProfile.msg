# WindProfile.msg — wind forecast projected on the track
std_msgs/Header header
float64[] position_m
float64[] along_track_mps # component along the direction of travel; positive = tailwind
