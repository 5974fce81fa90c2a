"""The autopilot: a PX4-compatible flight stack and its MAVLink endpoint.

`service` drives the vehicle in `sim` through its ESC inputs, exactly as PX4
drives real motors, and speaks MAVLink 2 with PX4's conventions so that
MAVSDK, pymavlink, MAVProxy and QGroundControl fly it unmodified.
"""
