# Example deployment for a real lab: OptiTrack (Motive) mocap and three ArduCopter-class quadrotors
# reached over Wi-Fi (e.g. an ESP8266/ESP32 MAVLink bridge per drone). Fly the paper's experiment
# triangle. Copy this file, adapt every value marked ADAPT, then:
#   swarm check  this.yaml                  # offline: rigidity, ids, endpoints, limits
#   swarm run    this.yaml --dry-run        # live mocap + links, nothing armed or sent
#   swarm run    this.yaml --out runs/lab1  # fly; Ctrl-C lands all, a second Ctrl-C stops the motors
#   swarm estop  this.yaml                  # from any other terminal: cut every motor now
name: lab_experiment_triangle_2d
formation:
  dimension: 2
  rho: 0.15                      # virtual rod height h_c (m)
  agents: [1, 2, 3]
  leaders: [1, 2]
  edges: complete
  desired:
    shape: {1: [0.0, 0.0], 2: [1.0, 0.0], 3: [0.5, 0.8660254037844386]}
control: {kp: 0.2, ke: 0.1, alpha: 0.5, v_max: 0.4}
leaders_motion:
  - {from: 0.0, velocity: [0.05, 0.0, 0.0]}
  - {from: 9.0, velocity: [0.0, 0.05, 0.0]}
  - {from: 19.0, velocity: [-0.05, 0.0, 0.0]}

vehicles:                        # ADAPT: one entry per agent
  1:
    sysid: 1                     # the vehicle's SYSID_THISMAV
    mavlink: "udpout:192.168.4.11:14550"   # pymavlink endpoint: the bridge's IP and port
    rigid_body: cf1              # Motive rigid body name
    body_rotation: [1.0, 0.0, 0.0, 0.0]    # vehicle body axes in the rigid body's frame [w,x,y,z]
    heading_offset_deg: 0        # expected angle of the vehicle's NED frame from the mocap world
  2: {sysid: 2, mavlink: "udpout:192.168.4.12:14550", rigid_body: cf2, heading_offset_deg: 0}
  3: {sysid: 3, mavlink: "udpout:192.168.4.13:14550", rigid_body: cf3, heading_offset_deg: 0}
  # serial telemetry radios instead:  mavlink: /dev/ttyUSB0   baud: 57600

mocap:
  type: natnet                   # the in-process NatNet decoder; optitrack = libmotioncapture (docs/mocap.md)
  hostname: 192.168.1.10         # ADAPT: the Motive PC
  up_axis: y                     # Motive streams Y-up by default (Z-up if set in Motive's streaming pane)

relay_mocap:                     # indoor vehicles without GPS need their own pose as an estimate
  enabled: true
  message: VISION_POSITION_ESTIMATE
  rate: 40

signing:                         # MAVLink 2 signing; the key never goes into files or logs
  key_env: FTISS_MAVLINK_KEY     # export FTISS_MAVLINK_KEY=... (64 hex digits, or a passphrase)

flight:
  clock: wall
  takeoff_height: 1.0
  hover_time: 3.0
  takeoff: staggered
  stagger: 2.0
  start_positions: {1: [0.0, 0.0, 1.0], 2: [1.0, 0.0, 1.0], 3: [0.1, 0.6, 1.0]}
  duration: 30.0

limits:                          # ADAPT to the flight area
  max_horizontal_speed: 0.5
  max_vertical_speed: 0.3
  geofence: {min: [-1.5, -1.5, 0.0], max: [2.5, 2.5, 2.0]}
  min_separation: 0.3
  mocap_timeout: 0.3
  mocap_land_timeout: 1.5
  link_timeout: 2.0
  low_battery_voltage: 3.4       # per cell of a 1S pack; use the pack voltage for larger vehicles
  guid_timeout: 1.0
  fs_gcs_timeout: 3.0
