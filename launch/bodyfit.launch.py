"""Launch the live pipeline: stereo_node, silhouette_node and tracker_node in one namespace.

Usage (machines with the ROS 2 CLI)::

    ros2 launch bodyfit_ros bodyfit.launch.py
    ros2 launch bodyfit_ros bodyfit.launch.py use_pipeline:=true clicks_file:=clicks.yaml
    ros2 launch bodyfit_ros bodyfit.launch.py namespace:=/cam params_file:=my_bodyfit.yaml

``namespace`` (default ``/stereo``) places every topic (``<ns>/left/image_raw`` ...
``<ns>/joint_states``), ``params_file`` (default: the installed ``config/bodyfit.yaml``,
sections ``/**/stereo_node`` and so on) sets the parameters, ``clicks_file`` (default
none: the tracker initialises from ``/clicked_point`` or automatically) is the tracker's
``init.clicks_file``, and ``use_pipeline:=true`` runs the one-process ``pipeline``
executable (the same three nodes, same names, topics and parameters, images not
serialised between them) instead of three processes.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'bodyfit_ros'


def generate_launch_description():
    """The launch description (arguments, then the nodes or the pipeline)."""
    default_params = os.path.join(get_package_share_directory(PACKAGE), 'config',
                                  'bodyfit.yaml')
    namespace = LaunchConfiguration('namespace')
    params_file = LaunchConfiguration('params_file')
    clicks = {'init.clicks_file': LaunchConfiguration('clicks_file')}
    separate = UnlessCondition(LaunchConfiguration('use_pipeline'))
    together = IfCondition(LaunchConfiguration('use_pipeline'))
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='/stereo',
                              description='Namespace of every topic (the cameras\').'),
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='Parameters file (sections per node name).'),
        DeclareLaunchArgument('clicks_file', default_value='',
                              description='clicks.yaml to initialise the tracker from.'),
        DeclareLaunchArgument('use_pipeline', default_value='false',
                              description='Run the three nodes in one process.'),
        Node(package=PACKAGE, executable='stereo_node', name='stereo_node',
             namespace=namespace, parameters=[params_file], output='screen',
             condition=separate),
        Node(package=PACKAGE, executable='silhouette_node', name='silhouette_node',
             namespace=namespace, parameters=[params_file], output='screen',
             condition=separate),
        Node(package=PACKAGE, executable='tracker_node', name='tracker_node',
             namespace=namespace, parameters=[params_file, clicks], output='screen',
             condition=separate),
        # No name=: it would rename all three nodes of the process to one name.
        Node(package=PACKAGE, executable='pipeline', namespace=namespace,
             parameters=[params_file, clicks], output='screen', condition=together),
    ])
