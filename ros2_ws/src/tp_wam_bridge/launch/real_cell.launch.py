"""The real WAM cell: two cameras, the bridge on a hardware backend, optionally the policy.

    ros2 launch tp_wam_bridge real_cell.launch.py udp_host:=192.168.1.20 udp_local_host:=192.168.1.10
    ros2 launch tp_wam_bridge real_cell.launch.py backend:=barrett_ros2 front_source:=/dev/video0
    ros2 launch tp_wam_bridge real_cell.launch.py ckpt:=runs/mug/checkpoints/LATEST device:=cuda

The policy only proposes chunks: the arm follows them after `ros2 service call /tp/set_mode ...` asks the
bridge for POLICY mode (see docs/ros_bringup.md), and the operator takes over on the leader at any time.
"""

import sys
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import LifecycleNode, Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import ExecutableInPackage

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cell_launch_actions import required  # noqa: E402 - beside this file

# Only launch, launch_ros and the standard library here (see sim_cell.launch.py).


def generate_launch_description():
    arg = LaunchConfiguration
    string = lambda name: ParameterValue(arg(name), value_type=str)  # noqa: E731 - '0' must stay a string
    ckpt_given = IfCondition(PythonExpression(["'", arg("ckpt"), "' != ''"]))

    def camera(name):
        return Node(
            package="tp_wam_bridge", executable="camera", name=f"camera_{name}", output="screen",
            condition=IfCondition(arg("cameras")),
            parameters=[{"camera_name": name, "spec": string("spec"), "source": string(f"{name}_source"),
                         "camera_info_file": string(f"{name}_calibration")}],
        )

    return LaunchDescription([
        DeclareLaunchArgument("spec", default_value="cell_real", description="cell spec (built-in name or YAML)"),
        DeclareLaunchArgument("backend", default_value="udp", description="udp | barrett_ros2"),
        DeclareLaunchArgument("udp_host", default_value="127.0.0.1",
                              description="host of the libbarrett-side real-time server (udp backend)"),
        DeclareLaunchArgument("udp_port", default_value="15500", description="its UDP port"),
        DeclareLaunchArgument("udp_local_host", default_value="127.0.0.1",
                              description="this PC's address on the WAM network (what the bridge binds)"),
        DeclareLaunchArgument("bridge_config", default_value="",
                              description="bridge gains/limits YAML ('' = the built-in defaults)"),
        DeclareLaunchArgument("cameras", default_value="true", description="start the two camera nodes"),
        DeclareLaunchArgument("front_source", default_value="/dev/video0",
                              description="fixed camera: index, /dev/videoN, pipeline, URL or file"),
        DeclareLaunchArgument("wrist_source", default_value="/dev/video2", description="wrist camera source"),
        DeclareLaunchArgument("front_calibration", default_value="", description="camera_calibration YAML"),
        DeclareLaunchArgument("wrist_calibration", default_value="", description="camera_calibration YAML"),
        DeclareLaunchArgument("ckpt", default_value="", description="checkpoint to run; '' = no policy"),
        DeclareLaunchArgument("device", default_value="cpu", description="policy torch device"),
        DeclareLaunchArgument("nfe", default_value="10", description="policy integration steps"),
        DeclareLaunchArgument("record", default_value="", description="record the demo topics into this bag"),
        camera("front"),
        camera("wrist"),
        Node(
            package="tp_wam_bridge", executable="bridge", name="bridge", output="screen",
            parameters=[{
                "spec": string("spec"),
                "backend": string("backend"),
                "config": string("bridge_config"),
                "udp.host": string("udp_host"),
                "udp.port": ParameterValue(arg("udp_port"), value_type=int),
                "udp.local_host": string("udp_local_host"),
            }],
            on_exit=required("bridge exited"),
        ),
        LifecycleNode(
            package="tp_policy_node", executable="policy", name="policy", namespace="", output="screen",
            condition=ckpt_given,
            parameters=[{"ckpt": string("ckpt"), "device": string("device"), "spec": string("spec"),
                         "nfe": ParameterValue(arg("nfe"), value_type=int)}],
        ),
        ExecuteProcess(
            cmd=[ExecutableInPackage("bag_process", "tp_wam_bridge"), "record-demo", "--spec", arg("spec"),
                 "--out", arg("record")],
            condition=IfCondition(PythonExpression(["'", arg("record"), "' != ''"])), output="screen",
            on_exit=required("the recorder exited"),
            sigterm_timeout="30",  # the recorder flushes its cache on Ctrl-C: give it time on a busy machine
        ),
    ])
