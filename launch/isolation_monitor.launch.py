"""The isolation_monitor suite on a ROS 2 Jazzy install, as managed (lifecycle) nodes brought up by launch.

    ros2 launch isolation_monitor isolation_monitor.launch.py
    ros2 launch isolation_monitor isolation_monitor.launch.py namespace:=/lab1 facility_file:=/etc/lab1.yaml
    ros2 launch isolation_monitor isolation_monitor.launch.py params_file:=my.params.yaml aggregator:=false

Each node starts unconfigured (autostart false); launch configures it, and activates it once configured. A node
whose configure fails (a facility file with a mistake) stays unconfigured and says why in its log; the monitor's
interlock is then absent, which a consumer reads as not OK. The diagnostic_aggregator groups this namespace's
statuses for rqt_robot_monitor: its analyzers are generated for the `namespace` argument (ros/analyzers.py; the
root namespace's is config/diagnostic_analyzers.yaml), so /lab1, /lab2 and /sim never share a group, and its
outputs are remapped into the namespace (`<ns>/diagnostics_agg`, `<ns>/diagnostics_toplevel_state`), one
aggregator per facility. test/test_package.py checks what this file names: executables, parameters, files.
"""

import tempfile
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.conditions import IfCondition
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from launch_ros.substitutions import FindPackageShare
from lifecycle_msgs.msg import Transition

PACKAGE = "isolation_monitor"
# console scripts of this package, each run under its own name as a managed node
MANAGED_NODES = ("rigid_body_model", "modal_identifier", "deviation_monitor")
PARAMS_FILE = ("config", "isolation_monitor.params.yaml")
AGGREGATOR = ("diagnostic_aggregator", "aggregator_node")  # package, executable
AGGREGATOR_OUTPUTS = ("/diagnostics_agg", "/diagnostics_toplevel_state")  # remapped into the namespace


def _transition(node: LifecycleNode, transition_id: int) -> EmitEvent:
    return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node), transition_id=transition_id))


def _aggregator(context) -> list:
    """The aggregator of this namespace: analyzers generated for it, outputs remapped into it."""
    from isolation_monitor.bringup import normalise_namespace
    from isolation_monitor.ros.analyzers import write

    namespace = normalise_namespace(LaunchConfiguration("namespace").perform(context) or "/")
    analyzers = write(Path(tempfile.mkdtemp(prefix="isolation_monitor_")) / "analyzers.yaml", [namespace])
    ns = namespace.rstrip("/")
    package, executable = AGGREGATOR
    return [Node(package=package, executable=executable, namespace=namespace, output="screen",
                 parameters=[str(analyzers)], remappings=[(topic, ns + topic) for topic in AGGREGATOR_OUTPUTS])]


def generate_launch_description() -> LaunchDescription:
    namespace = LaunchConfiguration("namespace")
    arguments = [
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the nodes and their topics "
                              "(one per facility)"),
        DeclareLaunchArgument("facility_file", default_value="", description="facility YAML file (empty: the "
                              "bundled 350 t reference facility)"),
        DeclareLaunchArgument("params_file", default_value=PathJoinSubstitution([FindPackageShare(PACKAGE),
                                                                                  *PARAMS_FILE]),
                              description="ROS parameter YAML for the nodes (/**/<node> keys)"),
        DeclareLaunchArgument("use_sim_time", default_value="false", description="follow /clock"),
        DeclareLaunchArgument("aggregator", default_value="true", description="start diagnostic_aggregator"),
    ]
    actions = []
    for name in MANAGED_NODES:
        node = LifecycleNode(package=PACKAGE, executable=name, name=name, namespace=namespace, output="screen",
                             parameters=[LaunchConfiguration("params_file"),
                                         {"facility_file": LaunchConfiguration("facility_file"),
                                          "use_sim_time": LaunchConfiguration("use_sim_time"),
                                          "autostart": False}])
        # activate after configure only (not again after a deliberate deactivate)
        activate = RegisterEventHandler(OnStateTransition(target_lifecycle_node=node, start_state="configuring",
                                                          goal_state="inactive",
                                                          entities=[_transition(node,
                                                                                Transition.TRANSITION_ACTIVATE)]))
        actions += [node, activate, _transition(node, Transition.TRANSITION_CONFIGURE)]
    actions.append(OpaqueFunction(function=_aggregator, condition=IfCondition(LaunchConfiguration("aggregator"))))
    return LaunchDescription([*arguments, *actions])
