# TrainState.msg — kinematics measured on board
std_msgs/Header header
float64 position_m        # curvilinear abscissa of the train head along the line, from the line origin
float64 speed_mps
