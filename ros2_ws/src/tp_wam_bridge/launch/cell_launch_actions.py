"""Launch actions and substitutions the cell's launch files share (launch, launch_ros and the standard library only:
`ros2 launch` runs them under ROS's own interpreter). The launch files import this module from their own folder."""

import subprocess

from launch.actions import OpaqueFunction, Shutdown
from launch.substitution import Substitution
from launch.substitutions import LaunchConfiguration
from launch_ros.substitutions import ExecutableInPackage


def required(reason: str, clean_exit_ends_it: bool = False) -> OpaqueFunction:
    """`on_exit` of a process the cell needs: its death ends the launch. Not while the launch is already ending, nor
    for a node that exits cleanly (code 0: its Ctrl-C, which may reach it before the launch's own): a second
    Shutdown event would shut launch_ros's adapter down twice ("Cannot shutdown a ROS adapter that is not
    running"). `clean_exit_ends_it`: a process whose clean end is the end (a bag player at the end of its bag)."""

    def end(context):
        code = getattr(context.locals.event, "returncode", 1)
        if context.is_shutdown or (code == 0 and not clean_exit_ends_it):
            return []
        return [Shutdown(reason=reason)]

    return OpaqueFunction(function=end)


_CHECKPOINT_SPECS: dict[str, str] = {}  # ckpt:= -> its spec argument, once per launch process


class LaunchCellSpec(Substitution):
    """The launch's cell spec: `spec:=` when given, else the spec checkpoint `ckpt:=` runs on in the simulated cell
    (tp_policy_node's `checkpoint_spec`: its own, e.g. cell_sim_jpeg_held for JPEG cameras and the held hand
    command), else `default`. Every node of the launch gets the same one, so the simulator renders what the policy
    was trained on."""

    def __init__(self, default: str = "cell_sim") -> None:
        super().__init__()
        self.default = default

    def describe(self) -> str:
        return "spec:=, else the checkpoint's own cell spec, else " + self.default

    def perform(self, context) -> str:
        given = LaunchConfiguration("spec").perform(context)
        if given:
            return given
        ckpt = LaunchConfiguration("ckpt").perform(context)
        if not ckpt:
            return self.default
        if ckpt not in _CHECKPOINT_SPECS:
            exe = ExecutableInPackage("checkpoint_spec", "tp_policy_node").perform(context)
            proc = subprocess.run([exe, ckpt], capture_output=True, text=True, timeout=300)
            if proc.returncode != 0:
                raise RuntimeError(f"the cell spec of ckpt:={ckpt}: {proc.stderr.strip() or proc.returncode}")
            _CHECKPOINT_SPECS[ckpt] = proc.stdout.strip().splitlines()[-1]
        return _CHECKPOINT_SPECS[ckpt]
