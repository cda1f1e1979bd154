# Status of the controller, published every control step on ~/status.
# Units: SI throughout, angles in radians, torques in N m, times in s.

uint8 MODE_IDLE=0           # no torque commanded
uint8 MODE_COG=1            # COG mode (paper Eqs. 15-17)
uint8 MODE_SHAPE=2          # shape mode (paper Eqs. 19-21)
uint8 MODE_HOLD=3           # holding the current shape
uint8 MODE_FAULT=4          # fault: see fault_code and fault_text
uint8 MODE_PROFILE=5        # a stored plan's open-loop torque profile (before its modes take over)

uint8 FAULT_NONE=0
uint8 FAULT_INPUT_TIMEOUT=1 # no fresh rolling_state within the timeout
uint8 FAULT_INPUT_MISSING=2 # no rolling_state received yet
uint8 FAULT_INPUT_INVALID=3 # rolling_state.valid false, NaN or unknown contact case
uint8 FAULT_SINGULAR=4      # condition number above cond_limit
uint8 FAULT_MODEL=5         # the model could not be evaluated

std_msgs/Header header      # stamp: time the command was computed

uint8 mode                  # one of MODE_*
string mode_name            # idle|cog|shape|hold|fault|profile
string strategy             # switching|cog|shape|passive
string contact_case         # active contact case id (config/cases.yaml)

float64 kappa               # dimensionless gain of phi_grav in the desired phi_G acceleration
float64 phi_g               # rad, COG angle used for this step
float64 phi_g_ddot_desired  # rad/s^2
float64 phi_g_ddot_achieved # rad/s^2, after torque saturation
float64 phi_grav            # rad/s^2, gravity-only phi_G acceleration (paper Eq. 18)

float64 condition_number    # condition number of the active mode's matrix (M_G or M_S)
float64 cond_limit          # above this the configuration counts as singular

string[] joint_names        # actuated joints, e.g. [left_motor_joint, right_motor_joint]
float64[] torque_commanded  # N m, per joint_names, before saturation
float64[] torque_saturated  # N m, per joint_names, as sent
bool saturated              # true when any torque was clipped

float64 compute_time        # s, wall time of this control step
float64 input_age           # s, age of the rolling_state used
uint8 fault_code            # one of FAULT_*
string fault_text           # empty when fault_code is FAULT_NONE; otherwise names the bad value
