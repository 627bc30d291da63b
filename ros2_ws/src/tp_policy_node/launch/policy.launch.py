"""The policy node alone, its lifecycle driven by launch: configure on start, activate once inactive.

    ros2 launch tp_policy_node policy.launch.py ckpt:=runs/mug/checkpoints/LATEST device:=cuda

Beside a running bridge and cameras (real or simulated cell). `ros2 lifecycle set /policy deactivate`
stops the chunks; `activate` resumes them.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from launch_ros.parameter_descriptions import ParameterValue
from lifecycle_msgs.msg import Transition


def generate_launch_description():
    arg = LaunchConfiguration
    policy = LifecycleNode(
        package="tp_policy_node", executable="policy", name="policy", namespace="", output="screen",
        parameters=[{
            "ckpt": ParameterValue(arg("ckpt"), value_type=str),
            "device": ParameterValue(arg("device"), value_type=str),
            "nfe": ParameterValue(arg("nfe"), value_type=int),
            "sampler": ParameterValue(arg("sampler"), value_type=str),
            "spec": ParameterValue(arg("spec"), value_type=str),
            "autostart": False,  # launch drives the transitions below
        }],
    )
    configure = EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(policy),
                                            transition_id=Transition.TRANSITION_CONFIGURE))
    activate_when_inactive = RegisterEventHandler(OnStateTransition(
        target_lifecycle_node=policy, start_state="configuring", goal_state="inactive",
        entities=[EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(policy),
                                              transition_id=Transition.TRANSITION_ACTIVATE))],
    ))
    return LaunchDescription([
        DeclareLaunchArgument("ckpt", description="checkpoint directory or run directory"),
        DeclareLaunchArgument("device", default_value="cpu", description="torch device"),
        DeclareLaunchArgument("nfe", default_value="10", description="integration steps per chunk"),
        DeclareLaunchArgument("sampler", default_value="", description="'' (method default), ode, sde, heun, ..."),
        DeclareLaunchArgument("spec", default_value="", description="this cell's spec, checked against the checkpoint"),
        activate_when_inactive,
        policy,
        configure,
    ])
