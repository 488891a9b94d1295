# Journey.msg — the journey the replanner plans for (SI units)
std_msgs/Header header
string journey_id
string line_id
string train_id
float64 origin_m
float64 destination_m
float64 departure_time_s          # clock time of the departure
float64 scheduled_arrival_time_s  # clock time of the scheduled arrival at destination_m
float64[] timing_point_position_m # optional intermediate timing points
float64[] timing_point_earliest_s # clock times; NaN = unbounded
float64[] timing_point_latest_s
