"""The simulated WAM cell on ROS: sim_cell (arms, hand, scene, cameras), the bridge, optionally the policy.

    ros2 launch tp_wam_bridge sim_cell.launch.py                       # teleop-ready simulated cell
    ros2 launch tp_wam_bridge sim_cell.launch.py ckpt:=runs/demo/train/temporal   # on the checkpoint's own spec
    ros2 launch tp_wam_bridge sim_cell.launch.py use_sim_time:=true real_time_factor:=0.5
    ros2 launch tp_wam_bridge sim_cell.launch.py operator:=ph record:=demos/sim_000
    ros2 launch tp_wam_bridge sim_cell.launch.py task:=place operator:=mh seed:=3
    ros2 launch tp_wam_bridge sim_cell.launch.py spec:=cell_sim_privileged task:=place seed:=4 \
        replay_demo:=runs/demo/data/demos.hdf5:demo_4 use_sim_time:=true   # a demo through the policy node

The bridge and the policy are the very nodes that run on the real cell; only the backend differs.
With use_sim_time:=true the simulator is the clock (/clock) and may run slower than real time.
"""

import sys
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import LifecycleNode, Node, SetParameter
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import ExecutableInPackage

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cell_launch_actions import LaunchCellSpec, required  # noqa: E402 - beside this file

# Launch files import only launch, launch_ros and the standard library: `ros2 launch` runs them under ROS's own
# interpreter, which need not see the project's venv. What needs the cell spec (the recorder's topic list)
# runs in tp_wam_bridge's `bag_process` executable, and the checkpoint's spec comes from tp_policy_node's
# `checkpoint_spec` (LaunchCellSpec). A process of the cell that dies ends the whole launch.


def generate_launch_description():
    arg = LaunchConfiguration
    string = lambda name: ParameterValue(arg(name), value_type=str)  # noqa: E731 - never YAML-parse paths
    spec = ParameterValue(LaunchCellSpec(), value_type=str)  # spec:=, else the checkpoint's, else cell_sim
    ckpt_given = IfCondition(PythonExpression(["'", arg("ckpt"), "' != '' or '", arg("replay_demo"), "' != ''"]))
    sim_clock = PythonExpression(["'sim' if '", arg("use_sim_time"), "'.lower() == 'true' else 'wall'"])
    return LaunchDescription([
        DeclareLaunchArgument("spec", default_value="",
                              description="cell spec (built-in name or YAML); '' = the checkpoint's own (ckpt:=), "
                                          "else cell_sim"),
        DeclareLaunchArgument("seed", default_value="0", description="scene seed (mug and peg placement)"),
        DeclareLaunchArgument("sim_config", default_value="", description="simulated cell YAML ('' = built-in)"),
        DeclareLaunchArgument("task", default_value="",
                              description="lift | place | hang ('' = the sim config's task, hang for the built-in)"),
        DeclareLaunchArgument("ckpt", default_value="", description="checkpoint to run; '' = no policy"),
        DeclareLaunchArgument("replay_demo", default_value="",
                              description="DATASET.hdf5:DEMO: the policy node plays that demo's rows as its chunks"),
        DeclareLaunchArgument("device", default_value="cpu", description="policy torch device"),
        DeclareLaunchArgument("threads", default_value="1", description="policy CPU threads (0 = all cores)"),
        DeclareLaunchArgument("nfe", default_value="10", description="policy integration steps"),
        DeclareLaunchArgument("replan", default_value="execute",
                              description="execute (receding horizon: predict 16, execute 8) | tick"),
        DeclareLaunchArgument("backend", default_value="auto", description="policy backend: auto|eager|onnx|int8"),
        DeclareLaunchArgument("use_sim_time", default_value="false",
                              description="the simulator publishes /clock and every node follows it"),
        DeclareLaunchArgument("real_time_factor", default_value="1.0",
                              description="simulated seconds per wall second (with use_sim_time:=true)"),
        DeclareLaunchArgument("operator", default_value="none",
                              description="none | ph | mh: the scripted teleoperator drives the leader"),
        DeclareLaunchArgument("bridge_config", default_value="",
                              description="bridge gains/limits YAML ('' = the built-in defaults)"),
        DeclareLaunchArgument("record", default_value="", description="record the demo topics into this bag"),
        DeclareLaunchArgument("cameras", default_value="true", description="render and publish the two cameras"),
        DeclareLaunchArgument("port", default_value="15510", description="UDP port of the simulated arms (127.0.0.1)"),
        SetParameter(name="use_sim_time", value=arg("use_sim_time")),
        Node(
            package="tp_wam_bridge", executable="sim_cell", name="sim_cell", output="screen",
            parameters=[{
                "spec": spec,
                "config": string("sim_config"),
                "seed": ParameterValue(arg("seed"), value_type=int),
                "task": string("task"),
                "clock": sim_clock,
                "real_time_factor": ParameterValue(arg("real_time_factor"), value_type=float),
                "operator": string("operator"),
                "port": ParameterValue(arg("port"), value_type=int),
                "cameras": ParameterValue(arg("cameras"), value_type=bool),
            }],
            on_exit=required("sim_cell exited"),
        ),
        Node(
            package="tp_wam_bridge", executable="bridge", name="bridge", output="screen",
            parameters=[{"spec": spec, "backend": "sim", "config": string("bridge_config"),
                         "sim.port": ParameterValue(arg("port"), value_type=int)}],
            on_exit=required("bridge exited"),
        ),
        LifecycleNode(
            package="tp_policy_node", executable="policy", name="policy", namespace="", output="screen",
            condition=ckpt_given,
            parameters=[{"ckpt": string("ckpt"), "replay_demo": string("replay_demo"), "device": string("device"),
                         "spec": spec, "nfe": ParameterValue(arg("nfe"), value_type=int),
                         "replan": string("replan"), "backend": string("backend"),
                         "threads": ParameterValue(arg("threads"), value_type=int)}],
        ),
        ExecuteProcess(
            cmd=[ExecutableInPackage("bag_process", "tp_wam_bridge"), "record-demo", "--spec", LaunchCellSpec(),
                 "--out", arg("record"), "--use-sim-time", arg("use_sim_time")],
            condition=IfCondition(PythonExpression(["'", arg("record"), "' != ''"])), output="screen",
            on_exit=required("the recorder exited"),
            sigterm_timeout="30",  # the recorder flushes its cache on Ctrl-C: give it time on a busy machine
        ),
    ])
