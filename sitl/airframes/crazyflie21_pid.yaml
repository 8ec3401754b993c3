# Crazyflie PID cascade gains for the SITL onboard controller (sitl/vehicles.py).
# Units follow the firmware: positions m, velocities m/s, angles deg, rates deg/s,
# thrust and torque commands in motor PWM counts (0..65535).
# Source of every gain: bitcraze/crazyflie-firmware src/platform/interface/platform_defaults_cf2.h
# at commit 0555cb1273fa0504bcc553cb41883fa7030d8485 (PID_* defines), consumed by
# src/modules/src/controller/position_controller_pid.c (commit 42f1a94b) and
# attitude_pid_controller.c (commit 47f59998); structure from controller_pid.c and
# power_distribution_quadrotor.c (legacy mixer).  Names below mirror the #defines.

source: "crazyflie-firmware platform_defaults_cf2.h @0555cb12 (PID_* defines), position_controller_pid.c @42f1a94b, attitude_pid_controller.c @47f59998, pid.c @1d9beedb"

position_rate_hz: 100     # POSITION_RATE (firmware stabilizer: 100 Hz)
attitude_rate_hz: 500     # ATTITUDE_RATE (firmware stabilizer: 500 Hz)

# position loop -> velocity setpoint (m/s); x, y in the body-yaw-aligned frame, z world
pos_kp: [2.0, 2.0, 2.0]   # PID_POS_X_KP, PID_POS_Y_KP, PID_POS_Z_KP
pos_ki: [0.0, 0.0, 0.5]   # PID_POS_*_KI
pos_kd: [0.0, 0.0, 0.0]   # PID_POS_*_KD
pos_vel_max: [1.0, 1.0, 1.0]  # PID_POS_VEL_X/Y/Z_MAX; output limit = max * velMaxOverhead (z: max(zVelMax, 0.5))
vel_max_overhead: 1.10    # velMaxOverhead in position_controller_pid.c

# velocity loop -> roll/pitch (deg) and thrust (PWM)
vel_kp: [25.0, 25.0, 25.0]  # PID_VEL_X_KP, PID_VEL_Y_KP, PID_VEL_Z_KP
vel_ki: [1.0, 1.0, 15.0]    # PID_VEL_*_KI
vel_kd: [0.0, 0.0, 0.0]     # PID_VEL_*_KD
velocity_integral_xy: true  # SITL switch: false zeroes vel_ki[0:2] (the firmware has it on)
velocity_integral_z: true   # SITL switch: false zeroes vel_ki[2]
rp_limit: 20.0              # PID_VEL_ROLL_MAX / PID_VEL_PITCH_MAX (deg), "rpLimit"
rp_limit_overhead: 1.10     # rpLimitOverhead
thrust_base: 36000.0        # PID_VEL_THRUST_BASE (PWM)
thrust_min: 20000.0         # PID_VEL_THRUST_MIN (PWM)
thrust_scale: 1000.0        # thrustScale in position_controller_pid.c
integration_limit_default: 5000.0  # DEFAULT_PID_INTEGRATION_LIMIT (pid.h), used by pos/vel PIDs

# attitude loop -> rate setpoint (deg/s)
att_kp: [6.0, 6.0, 6.0]     # PID_ROLL_KP, PID_PITCH_KP, PID_YAW_KP
att_ki: [3.0, 3.0, 1.0]     # PID_ROLL_KI, PID_PITCH_KI, PID_YAW_KI
att_kd: [0.0, 0.0, 0.35]    # PID_ROLL_KD, PID_PITCH_KD, PID_YAW_KD
att_ilimit: [20.0, 20.0, 360.0]  # PID_*_INTEGRATION_LIMIT

# rate loop -> torque commands (PWM), saturated to int16
rate_kp: [250.0, 250.0, 120.0]   # PID_ROLL_RATE_KP, PID_PITCH_RATE_KP, PID_YAW_RATE_KP
rate_ki: [500.0, 500.0, 16.7]    # PID_*_RATE_KI
rate_kd: [2.5, 2.5, 0.0]         # PID_*_RATE_KD
rate_ilimit: [33.3, 33.3, 166.7] # PID_*_RATE_INTEGRATION_LIMIT
