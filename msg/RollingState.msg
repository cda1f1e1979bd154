# Stamped estimate of the rolling 5R robot's state (estimator output).
# Units: SI throughout, angles in radians, angular rates in rad/s, positions in m, speeds in m/s.
# Angles follow the active contact case's model labels (docs/architecture.md, config/cases.yaml).

std_msgs/Header header      # stamp: time of the sensor data the estimate is based on; frame_id: floor frame

bool valid                  # false: the fields below must not be used; see reason
string reason               # empty when valid; otherwise why the estimate is invalid

string contact_case         # active contact case id (config/cases.yaml)
string floor_link           # physical link resting on the floor, e.g. base_link
string pivot_joint          # physical joint the robot rolls about, e.g. right_base_joint

float64 phi                 # rad, angle of the floor link about the pivot (paper's phi)
float64 phi_dot             # rad/s
float64 phi_g               # rad, angle of the COG about the pivot from the floor (paper's phi_G, Eq. 11)
float64 phi_g_dot           # rad/s

float64 cog_x               # m, COG relative to the pivot, along the floor; the robot tips towards -x
                            # (cog_x < 0 once phi_g > pi/2)
float64 cog_y               # m, COG position relative to the pivot, normal to the floor (up)
float64 cog_x_dot           # m/s
float64 cog_y_dot           # m/s

float64[4] theta            # rad, model joint angles theta1..theta4 of the active case
float64[4] theta_dot        # rad/s, their rates

float64 closure_residual    # m, loop-closure residual of the measured joint angles, before the
                            # projection that gives theta (the estimator's consistency check)
