"""Kinematic and dynamic models of the WAM arms (pinocchio), inverse kinematics and URDF export."""
