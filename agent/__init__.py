"""The companion computer: tracker and DQN policy (issues 4 and 5).

It will see only MAVLink and Zenoh, never `sim` or `service`, so that a real
autopilot and camera can replace the SITL unchanged.
"""

from pathlib import Path

WEIGHTS_DIR = Path(__file__).with_name("weights")  # the shipped weights (package data)
