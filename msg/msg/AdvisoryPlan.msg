# AdvisoryPlan.msg — the recommended driver command and the speed profile it gives (SI units)
uint8 STATUS_OK=0
uint8 STATUS_DEGRADED=1      # last valid plan kept: a replan failed or ran over its budget
uint8 STATUS_STALE=2         # inputs (train state) are too old to trust the plan
uint8 STATUS_INFEASIBLE=3    # the schedule cannot be met; the plan is the fastest one
uint8 STATUS_NONE=4          # no plan yet
std_msgs/Header header
string plan_id
string journey_id
uint8 status
string status_reason
float64 planned_from_position_m
float64 planned_from_time_s
float64 destination_m
float64 scheduled_arrival_time_s
float64[] segment_start_m    # per segment: start position (the line's chainage: decreasing along a
                             # run towards decreasing chainage), command u in [-1, 1],
float64[] segment_end_m
float64[] u
float64[] planned_speed_mps  # planned speed and passing (clock) time at the segment start
float64[] passing_time_s
float64[] speed_limit_mps    # per segment: the lowest limit for the whole train over it
float64 predicted_energy_j   # net energy from planned_from_position_m to the destination
float64 arrival_time_error_s
float64 final_position_error_m
float64 final_speed_mps
float64 max_overspeed_mps
float64 replan_wall_s
float64[] restriction_start_m  # the temporary speed restrictions the plan obeys (the journey's):
float64[] restriction_end_m    # the line's chainage, start < end; the limit, m/s
float64[] restriction_limit_mps
