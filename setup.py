"""ament_python package for the BD (buoyancy-driven dumbbell) micro-robot."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'bd_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(include=['bd_ros', 'bd_ros.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    # ROS packages (rclpy, message packages) come from the system on a real ROS install and
    # from requirements-ros-wheels.txt in the quick start; they are deliberately not listed here.
    install_requires=['setuptools', 'numpy>=1.24', 'scipy>=1.10', 'PyYAML>=6', 'mcap>=1.2',
                      'mcap-ros2-support>=0.5', 'tqdm>=4.60'],
    # The extras (bd_ros.extras names the one a missing module belongs to; the quick start
    # installs them all): numba compiles the full model's kernels (without it the same code
    # runs as plain Python); matplotlib draws bd-report's plots; pyarrow and dask run bd-sweep;
    # gymnasium: the environments of bd_ros.gym; foxglove-sdk serves the live view
    # (foxglove_port).
    extras_require={'fast': ['numba>=0.57'], 'plots': ['matplotlib>=3.6'],
                    'sweep': ['pyarrow>=14', 'dask>=2022.12', 'distributed>=2022.12',
                              'matplotlib>=3.6'],
                    'gym': ['gymnasium>=1.0', 'matplotlib>=3.6'],
                    'view': ['foxglove-sdk>=0.30', 'matplotlib>=3.6']},
    zip_safe=True,
    maintainer='bd_ros developers',
    maintainer_email='bd_ros@example.com',
    description='Simulator and heading controller for the dumbbell micro-robot driven by '
                'flow oscillations (Vladimirov 2013), with MCAP logging and replay.',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            'dynamics_node = bd_ros.nodes.dynamics_node:main',
            'heading_controller_node = bd_ros.nodes.heading_controller_node:main',
            'cell_controller_node = bd_ros.nodes.cell_controller_node:main',
            'recorder_node = bd_ros.nodes.recorder_node:main',
            'replay_node = bd_ros.nodes.replay_node:main',
            'bd-sim = bd_ros.cli.sim:main',
            'bd-report = bd_ros.cli.report:main',
            'bd-log = bd_ros.cli.log:main',
            'bd-sweep = bd_ros.cli.sweep:main',
            'bd-demo = bd_ros.demo:main',
        ],
    },
)
