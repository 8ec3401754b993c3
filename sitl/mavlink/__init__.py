"""The ArduCopter-like MAVLink face of the SITL's vehicles.

copter: the vehicle logic (modes, arming, takeoff / land / RTL, GUIDED targets, failsafes, parameters),
protocol-free; codec: socket, pymavlink codec, signing, link faults; commands: messages -> Copter calls;
telemetry: the message encoders and stream rates; face: `MavlinkVehicle`, the four together.
"""
