"""Arbitration modes; the values are those of the tp_msgs/ArbitrationState constants (a test checks it)."""

from enum import IntEnum


class Mode(IntEnum):
    TELEOP = 0  # the leader drives the follower
    POLICY = 1  # the chunk executor drives the follower; the leader follows
    HOLD = 2  # the follower holds position
    ESTOP = 3  # latched emergency stop
