# Advice.msg — what the driver should do now
uint8 STATUS_OK=0
uint8 STATUS_DEGRADED=1
uint8 STATUS_STALE=2
uint8 STATUS_INFEASIBLE=3
uint8 STATUS_NONE=4
std_msgs/Header header
string plan_id
uint8 status
string action                # accelerate / hold / coast / brake / none
float64 u                    # recommended command now, [-1, 1]
float64 position_m
float64 speed_mps            # measured
float64 target_speed_mps     # planned speed here
float64 time_ahead_s         # + ahead of the plan's schedule, - behind
float64 predicted_energy_j   # plan's net energy for the rest of the journey
float64 consumed_energy_j    # net energy metered since the start of the run
string next_action             # the plan's next phase: accelerate / hold / coast / brake / none (in the last)
float64 next_action_position_m # where it begins (the line's chainage); NaN with none
float64 next_action_distance_m # how far ahead, m
float64 next_target_speed_mps  # the speed it holds (hold) or reaches at its end
float64 predicted_arrival_error_s # the arrival the plan and the train's place on it predict, less the scheduled one (+ late); NaN without a plan
float64 on_time_probability    # of the latest plan judged against the calibration's uncertainty (replanner calibration_file); NaN without one
float64 lead_s                 # action and u are the plan's where the train will be in lead_s at its speed: a change is shown a driver's reaction time before its point (replanner advice_lead_s; 0: at once)
string notice                  # what the line imposes on the current or next phase ("coast through the neutral section at km 70.0"); empty: nothing
float64 next_window_position_m # the next passing window ahead (the line's chainage; Journey.msg timing points); NaN: none
float64 next_window_earliest_s # its clock times (NaN: unbounded)
float64 next_window_latest_s
float64 next_window_planned_s  # when the plan passes it
