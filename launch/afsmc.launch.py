"""Start the AFSMC graph: pendulum_sim (or a rig's driver), afsmc_controller, orbit_reference.

    ros2 launch afsmc_pendulum afsmc.launch.py [plant:=sim|none] [mode:=lockstep|realtime]
        [autostart:=true|false] [log_level:=info] [namespace:=pendulum]
        [use_sim_time:=auto|true|false] [params_file:=my_params.yaml]

Each node loads its default config/<node>.yaml; `params_file` (a ROS params file, e.g. one
with `/**: ros__parameters:` entries for all three nodes) is loaded after it and overrides
it. `plant:=sim` starts the simulated plant in `mode`; when it ends (its duration is done and
it is stopped, or it dies) the whole launch shuts down. `plant:=none` starts no plant: a rig's
driver publishes joint_states and takes command (docs/rig.md); the reference then takes its
time from the measurements' stamps (time_source joint_states), so no /clock is needed.
`use_sim_time` is auto: the reference on the simulated plant's /clock (false without a plant),
the controller on the system clock (it answers each measurement at its stamp, no /clock
needed); true or false sets both. `autostart:=false` starts every node unconfigured (`ros2 lifecycle set`).
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchContext, LaunchDescription
from pendulum_sim.launch_settings import LOG_LEVELS, MODES, PLANTS, choice, node_settings

PACKAGE = "afsmc_pendulum"


def _argument(context: LaunchContext, name: str) -> str:
    return LaunchConfiguration(name).perform(context)


def _nodes(context: LaunchContext) -> list:
    config = Path(get_package_share_directory(PACKAGE)) / "config"
    settings = node_settings(*(_argument(context, name)
                               for name in ("plant", "mode", "autostart", "use_sim_time")))
    log_level = choice("log_level", _argument(context, "log_level"), LOG_LEVELS)
    namespace = LaunchConfiguration("namespace").perform(context)
    params_file = LaunchConfiguration("params_file").perform(context)
    actions: list = []
    for executable, overrides in settings.items():
        parameters: list = [str(config / f"{executable}.yaml")]
        if params_file:
            parameters.append(params_file)
        parameters.append(overrides)
        node = Node(package=PACKAGE, executable=executable, name=executable, namespace=namespace,
                    parameters=parameters, output="screen", emulate_tty=True,
                    arguments=["--ros-args", "--log-level", log_level])
        actions.append(node)
        if executable == "pendulum_sim":  # no plant, no loop: the launch ends with it
            actions.append(RegisterEventHandler(OnProcessExit(
                target_action=node,
                on_exit=[EmitEvent(event=Shutdown(reason="the plant (pendulum_sim) exited"))])))
    return actions


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("plant", default_value="sim", choices=list(PLANTS),
                              description="sim: the simulated plant; none: a rig's driver"),
        DeclareLaunchArgument("mode", default_value="lockstep", choices=list(MODES),
                              description="how the simulated plant steps"),
        DeclareLaunchArgument("autostart", default_value="true", choices=["true", "false"],
                              description="false: every node starts unconfigured"),
        DeclareLaunchArgument("log_level", default_value="info", choices=list(LOG_LEVELS),
                              description="log level of every node"),
        DeclareLaunchArgument("namespace", default_value="pendulum",
                              description="namespace of the nodes and their topics"),
        DeclareLaunchArgument("use_sim_time", default_value="auto",
                              choices=["auto", "true", "false"],
                              description="reference (and with true the controller) on /clock "
                                          "(auto: the reference, with plant:=sim)"),
        DeclareLaunchArgument("params_file", default_value="",
                              description="params file loaded after the default configs (optional)"),
        OpaqueFunction(function=_nodes),
    ])
