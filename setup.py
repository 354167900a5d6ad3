"""Packaging for empose: the ROS-free core (`empose_core`) and the ROS 2 nodes (`empose_ros`).

The same file serves `pip install .` and colcon's ament_python build (package `empose_ros`).
"""
from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'empose_ros'


def _data(dest, pattern):
    files = sorted(f for f in glob(pattern) if os.path.isfile(f))
    return [(dest, files)] if files else []


data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
    ('share/' + package_name, ['package.xml']),
]
data_files += _data('share/' + package_name + '/launch', 'launch/*launch.[pxy][yma]*')
data_files += _data('share/' + package_name + '/config', 'config/*.yaml')
data_files += _data('share/' + package_name + '/rviz', 'rviz/*.rviz')
data_files += _data('share/' + package_name + '/msg_defs', 'msg_defs/msg/*.msg')

console_scripts = ['empose = empose_core.cli.main:main']
# `ros2 run empose_ros sensor|estimator` needs these executables in lib/empose_ros (setup.cfg).
# They are generic names, so they are only installed in a sourced ROS 2 environment (colcon
# build); a plain `pip install` gets `empose node sensor|estimator` instead.
if os.environ.get('AMENT_PREFIX_PATH') or os.environ.get('EMPOSE_ROS_SCRIPTS') == '1':
    console_scripts += [
        'sensor = empose_ros.rclpy_runtime:sensor_main',
        'estimator = empose_ros.rclpy_runtime:estimator_main',
    ]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'tools', 'tools.*']),
    package_data={'empose_core': ['assets/body/*', 'assets/models/*/*', 'configs/*.yaml']},
    include_package_data=True,
    data_files=data_files,
    python_requires='>=3.10',
    # torch is deliberately unpinned above: any installed torch>=2.1 (e.g. the 2.13.0 CPU wheel) is accepted.
    install_requires=[
        'setuptools',
        'numpy>=1.23',
        'torch>=2.1',
        'pyyaml>=5.4',
        'tqdm>=4.60',
        'safetensors>=0.4',
        'matplotlib>=3.5',
    ],
    extras_require={
        'ros': ['rosbags>=0.11', 'mcap>=1.1', 'mcap-ros2-support>=0.5', 'cyclonedds>=0.10'],
        'test': ['pytest>=7', 'hypothesis>=6', 'scipy>=1.9',
                 'rosbags>=0.11', 'mcap>=1.1', 'mcap-ros2-support>=0.5', 'cyclonedds>=0.10'],
    },
    zip_safe=False,
    maintainer='empose developers',
    maintainer_email='dev@empose.dev',
    description='Full-body pose and shape in real time from sparse electromagnetic trackers (EM-POSE), '
                'with ROS 2 Jazzy nodes and a ROS-free PyTorch core.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': console_scripts,
    },
)
