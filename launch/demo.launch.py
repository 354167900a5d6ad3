"""The empose demo: simulated EM trackers -> estimator -> TF / markers, with static transforms and RViz.

    ros2 launch empose_ros demo.launch.py model:=<checkpoint> [rviz:=false] [rate:=120.0] [sensors:=12]
        [sim_actions:=arms,walking] [urdf:=true]

* empose_sensor (source simulator) publishes trackers at ``rate`` Hz;
* empose_estimator publishes body_estimate, /tf (empose/*), joint_states, robot_description, teleop/*,
  body_markers, /diagnostics and the static SMPL y-up -> REP-103 alignment em_source -> em_source_smpl;
* tf2_ros static_transform_publisher publishes world -> em_source (identity; put your calibration here);
* with urdf:=true, robot_state_publisher turns joint_states into the empose_urdf/* link frames
  (frame_prefix empose_urdf/, its own robot_description output remapped to empose_rsp/robot_description so
  that the estimator stays the only publisher of robot_description). Its URDF is generated here for the mean
  shape; the estimator's robot_description topic carries the current shape;
* with rviz:=true (default), rviz2 with the package's rviz/empose.rviz.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare


def _robot_state_publisher(context, *args, **kwargs):
    if LaunchConfiguration('urdf').perform(context).strip().lower() not in ('true', '1', 'yes'):
        return []  # the URDF is made only when asked for (it loads the body model)
    from empose_ros.urdf import urdf_for_betas

    rate = float(LaunchConfiguration('rate').perform(context))
    return [Node(
        package='robot_state_publisher', executable='robot_state_publisher', name='empose_rsp', output='screen',
        parameters=[{'robot_description': urdf_for_betas(), 'frame_prefix': 'empose_urdf/',
                     'publish_frequency': max(rate, 20.0)}],
        remappings=[('robot_description', 'empose_rsp/robot_description')],
    )]


def generate_launch_description():
    share = FindPackageShare('empose_ros')
    return LaunchDescription([
        DeclareLaunchArgument('model', description='checkpoint directory, run directory or shipped name'),
        DeclareLaunchArgument('rviz', default_value='true', description='start rviz2'),
        DeclareLaunchArgument('urdf', default_value='false',
                              description='start robot_state_publisher for the URDF human'),
        DeclareLaunchArgument('rate', default_value='120.0', description='tracker rate in Hz (up to 240)'),
        DeclareLaunchArgument('sensors', default_value='12', description="'12', '6' or sensor names"),
        DeclareLaunchArgument('sim_actions', default_value='arms,walking,lunges,jumping_jacks',
                              description='simulated actions, in turn'),
        DeclareLaunchArgument('use_sim_time', default_value='false', description='use /clock'),
        Node(
            package='empose_ros', executable='sensor', name='empose_sensor', output='screen',
            parameters=[PathJoinSubstitution([share, 'config', 'sensor.yaml']), {
                'source': 'simulator',
                'rate': ParameterValue(LaunchConfiguration('rate'), value_type=float),
                'sensors': ParameterValue(LaunchConfiguration('sensors'), value_type=str),
                'sim_actions': ParameterValue(LaunchConfiguration('sim_actions'), value_type=str),
                'use_sim_time': ParameterValue(LaunchConfiguration('use_sim_time'), value_type=bool),
            }],
        ),
        Node(
            package='empose_ros', executable='estimator', name='empose_estimator', output='screen',
            parameters=[PathJoinSubstitution([share, 'config', 'estimator.yaml']), {
                'model': ParameterValue(LaunchConfiguration('model'), value_type=str),
                'use_sim_time': ParameterValue(LaunchConfiguration('use_sim_time'), value_type=bool),
            }],
        ),
        Node(
            package='tf2_ros', executable='static_transform_publisher', name='empose_world_to_em_source',
            arguments=['--frame-id', 'world', '--child-frame-id', 'em_source'],
        ),
        OpaqueFunction(function=_robot_state_publisher),
        Node(
            package='rviz2', executable='rviz2', name='rviz2',
            arguments=['-d', PathJoinSubstitution([share, 'rviz', 'empose.rviz'])],
            condition=IfCondition(LaunchConfiguration('rviz')),
        ),
    ])
