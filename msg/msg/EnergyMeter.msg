# EnergyMeter.msg — cumulative energy at the pantograph since the start of the run
std_msgs/Header header
float64 consumed_j        # drawn from the catenary
float64 regenerated_j     # fed back to the catenary
