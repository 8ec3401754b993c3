"""Software-in-the-loop testbed: simulated Crazyflie-class quadrotors, wind, MAVLink and mocap faces.

This package never imports the ground station (`swarm`); it talks to it only through sockets.
"""
