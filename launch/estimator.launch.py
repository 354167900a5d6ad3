"""The empose estimator on its own: ros2 launch empose_ros estimator.launch.py model:=<checkpoint>.

Arguments: model (checkpoint directory / run directory / shipped name, required), calibration (the
subject's <subject>_offsets.npz, default none), params_file (default: the package's
config/estimator.yaml), namespace, use_sim_time (true for bag replay with --clock).
Subscribes to trackers (empose_msgs/TrackerArray); outputs: see docs/ros.md.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare


def generate_launch_description():
    default_params = PathJoinSubstitution([FindPackageShare('empose_ros'), 'config', 'estimator.yaml'])
    return LaunchDescription([
        DeclareLaunchArgument('model', description='checkpoint directory, run directory or shipped name'),
        DeclareLaunchArgument('calibration', default_value='',
                              description="the subject's <subject>_offsets.npz ('' = sensors on the skin)"),
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='ROS 2 parameter YAML of the estimator'),
        DeclareLaunchArgument('namespace', default_value='', description='namespace of the node'),
        DeclareLaunchArgument('use_sim_time', default_value='false', description='use /clock (bag replay)'),
        Node(
            package='empose_ros', executable='estimator', name='empose_estimator',
            namespace=LaunchConfiguration('namespace'), output='screen',
            parameters=[LaunchConfiguration('params_file'), {
                # value_type=str: a path or name must stay a string (launch would parse '123' as an int)
                'model': ParameterValue(LaunchConfiguration('model'), value_type=str),
                'calibration': ParameterValue(LaunchConfiguration('calibration'), value_type=str),
                'use_sim_time': ParameterValue(LaunchConfiguration('use_sim_time'), value_type=bool),
            }],
            additional_env={'RCUTILS_CONSOLE_STDOUT_LINE_BUFFERED': '1'},
        ),
    ])
