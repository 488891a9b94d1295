# Journey.msg — the journey the replanner plans for (SI units)
std_msgs/Header header
string journey_id
string line_id
string train_id
float64 origin_m
float64 destination_m
float64 departure_time_s          # clock time of the departure
float64 scheduled_arrival_time_s  # clock time of the scheduled arrival at destination_m
float64[] timing_point_position_m # optional passing windows (a train ahead, a junction slot): the line's chainage; passed without stopping
float64[] timing_point_earliest_s # clock times; NaN = unbounded
float64[] timing_point_latest_s
# temporary speed restrictions (track works) in force on the way: the line's chainage, start < end
# whichever way the train runs; the limit for the whole train, m/s. A journey received again with
# other restrictions is a new journey: the replanner plans it at once.
float64[] restriction_start_m
float64[] restriction_end_m
float64[] restriction_limit_mps
# low-adhesion stretches (leaf fall) on the way: the line's chainage, start < end whichever way the
# train runs; the adhesion coefficient in (0, 0.5]. Traction and braking force stay under adhesion x
# the adhesive weight there. Like the restrictions, other stretches make a new journey planned at once.
float64[] low_adhesion_start_m
float64[] low_adhesion_end_m
float64[] low_adhesion_coefficient
