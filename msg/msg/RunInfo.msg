# RunInfo.msg — one per run
std_msgs/Header header
string run_id
string line_id
string train_id
float64 mass_kg           # mass measured/declared for this run
float64 departure_position_m
float64 arrival_position_m
float64 scheduled_running_time_s
