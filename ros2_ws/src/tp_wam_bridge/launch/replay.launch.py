"""Replay a recorded demo against the simulated WAM, through the real bridge (and optionally the policy).

    ros2 launch tp_wam_bridge replay.launch.py bag:=demos/demo_012
    ros2 launch tp_wam_bridge replay.launch.py bag:=demos/demo_012 ckpt:=runs/mug/checkpoints/LATEST \
        record:=replays/demo_012
    python3 tools/compare_replay.py replays/demo_012        # simulated vs recorded follower, per joint

`ros2 bag play --clock` drives the clock; the recorded leader stream drives the simulated follower through
the bridge; the recorded cameras feed the policy (see tp_wam_bridge/serve/launch_plan.py for the topic
moves). `tools/replay.py BAG` does the same in one process, in lockstep, without ROS.
"""

import sys
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, TimerAction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import LifecycleNode, Node, SetParameter
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import ExecutableInPackage

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cell_launch_actions import required  # noqa: E402 - beside this file

# Only launch, launch_ros and the standard library here (see sim_cell.launch.py): the bag processes and their
# topic moves come from tp_wam_bridge's `bag_process` (tp_wam_bridge/serve/launch_plan.py).


def generate_launch_description():
    arg = LaunchConfiguration
    string = lambda name: ParameterValue(arg(name), value_type=str)  # noqa: E731
    ckpt_given = IfCondition(PythonExpression(["'", arg("ckpt"), "' != ''"]))
    bag_process = ExecutableInPackage("bag_process", "tp_wam_bridge")
    return LaunchDescription([
        DeclareLaunchArgument("bag", description="the recorded demo (a rosbag2 folder)"),
        DeclareLaunchArgument("spec", default_value="cell_sim", description="cell spec the demo was recorded with"),
        DeclareLaunchArgument("rate", default_value="1.0", description="playback rate"),
        DeclareLaunchArgument("start_delay", default_value="3.0", description="seconds before playback starts"),
        DeclareLaunchArgument("ckpt", default_value="", description="also run this checkpoint on the replay"),
        DeclareLaunchArgument("device", default_value="cpu", description="policy torch device"),
        DeclareLaunchArgument("record", default_value="", description="record the replay into this bag"),
        DeclareLaunchArgument("bridge_config", default_value="", description="bridge gains/limits YAML"),
        SetParameter(name="use_sim_time", value=True),
        ExecuteProcess(
            cmd=[bag_process, "record-replay", "--spec", arg("spec"), "--out", arg("record")],
            condition=IfCondition(PythonExpression(["'", arg("record"), "' != ''"])), output="screen",
            on_exit=required("the recorder exited"),
            sigterm_timeout="30",  # the recorder flushes its cache on Ctrl-C: give it time on a busy machine
        ),
        # Give the simulator, the bridge and the recorder time to come up before the first message; the
        # launch ends when the bag has played.
        TimerAction(period=arg("start_delay"), actions=[ExecuteProcess(
            cmd=[bag_process, "play-replay", "--spec", arg("spec"), "--bag", arg("bag"), "--rate", arg("rate")],
            output="screen", on_exit=required("the replayed bag ended", clean_exit_ends_it=True),
        )]),
        Node(
            package="tp_wam_bridge", executable="sim_cell", name="sim_cell", output="screen",
            parameters=[{
                "spec": string("spec"),
                "clock": "follow",
                "cameras": False,  # the recorded cameras are replayed
                "leader": "recorded",  # follows /recorded<leader topic>, where the bag's leader is replayed
            }],
            on_exit=required("sim_cell exited"),
        ),
        Node(
            package="tp_wam_bridge", executable="bridge", name="bridge", output="screen",
            parameters=[{"spec": string("spec"), "backend": "sim", "config": string("bridge_config")}],
            on_exit=required("bridge exited"),
        ),
        LifecycleNode(
            package="tp_policy_node", executable="policy", name="policy", namespace="", output="screen",
            condition=ckpt_given,
            parameters=[{"ckpt": string("ckpt"), "device": string("device"), "spec": string("spec")}],
        ),
    ])
