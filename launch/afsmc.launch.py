"""Start the AFSMC graph: pendulum_sim, afsmc_controller and orbit_reference (ROS 2 installs).

    ros2 launch afsmc_pendulum afsmc.launch.py [namespace:=pendulum] [use_sim_time:=true]
        [params_file:=my_params.yaml]

Each node loads its default config/<node>.yaml; `params_file` (a ROS params file, e.g. one
with `/**: ros__parameters:` entries for all three nodes) is loaded after it and overrides
it. use_sim_time applies to the controller and the reference; the plant publishes /clock
and always runs on system time.
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchContext, LaunchDescription

PACKAGE = "afsmc_pendulum"
#: executable (= node name) -> whether it runs on the plant's /clock
NODES = {"pendulum_sim": False, "afsmc_controller": True, "orbit_reference": True}


def _nodes(context: LaunchContext) -> list[Node]:
    config = Path(get_package_share_directory(PACKAGE)) / "config"
    namespace = LaunchConfiguration("namespace").perform(context)
    params_file = LaunchConfiguration("params_file").perform(context)
    use_sim_time = LaunchConfiguration("use_sim_time").perform(context).lower() in ("true", "1")
    nodes = []
    for executable, sim_time in NODES.items():
        parameters: list = [str(config / f"{executable}.yaml")]
        if params_file:
            parameters.append(params_file)
        if sim_time:
            parameters.append({"use_sim_time": use_sim_time})
        nodes.append(Node(package=PACKAGE, executable=executable, name=executable,
                          namespace=namespace, parameters=parameters, output="screen",
                          emulate_tty=True))
    return nodes


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="pendulum",
                              description="namespace of the three nodes and their topics"),
        DeclareLaunchArgument("use_sim_time", default_value="true",
                              description="controller and reference run on the plant's /clock"),
        DeclareLaunchArgument("params_file", default_value="",
                              description="params file loaded after the default configs (optional)"),
        OpaqueFunction(function=_nodes),
    ])
