"""Launch actions the cell's launch files share (launch and the standard library only: `ros2 launch` runs them under
ROS's own interpreter). The launch files import this module from their own folder."""

from launch.actions import OpaqueFunction, Shutdown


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
