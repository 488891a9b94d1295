# WindProfile.msg — wind forecast projected on the track
std_msgs/Header header
float64[] position_m      # the line's chainage, strictly increasing
float64[] along_track_mps # component along increasing chainage; positive = tailwind for a train running
                          # towards increasing position_m, a headwind for one running back
