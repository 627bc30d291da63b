"""The bridge's control core, ROS-free (architecture.md, "The bridge").

- bridge_core.py: `BridgeCore`, the 500 Hz cycle (the cell_io Controller) and its thread-safe inputs.
- loop.py: `ControlLoop`, lockstep or real time against absolute deadlines, with the timing record.
- coupling.py + wrist.py: TELEOP (J1-J4 bilateral PD, wrist orientation matching, leader feedback).
- executor.py + trajectory.py: POLICY (chunk validation, jerk-limited streaming with ruckig, clamps).
- arbitration.py + authority.py + link.py: modes and reasons, the operator-takeover law, link freshness.
- setpoint.py: PD references, torque/deviation/limit clamps, torque-exact blending.
- config.py + bridge_default.yaml: `BridgeConfig` (wam_facts.md gains, caps, timeouts).
"""
