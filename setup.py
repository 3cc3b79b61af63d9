"""Build script for softgrip_ros, an ament_python package (also pip-installable)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'softgrip_ros'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=[PACKAGE, PACKAGE + '.*']),
    # The dashboard's page, served from the installed package (no CDN, no internet).
    package_data={PACKAGE + '.dashboard': ['static/*']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/config/udev', glob('config/udev/*.rules')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
        ('share/' + PACKAGE + '/config/protocols', glob('config/protocols/*.yaml')),
        ('share/' + PACKAGE + '/config/plotjuggler', glob('config/plotjuggler/*.xml')),
        ('share/' + PACKAGE + '/config/foxglove', glob('config/foxglove/*.json')),
    ],
    # Dependencies live in package.xml (rosdep) and requirements.txt (pip); listing them here
    # too would let pip re-resolve the ROS wheels behind the pinned file's back.
    install_requires=[],
    zip_safe=True,
    maintainer='softgrip_ros developers',
    maintainer_email='softgrip@example.com',
    description='ROS 2 node suite for a soft-fingertip grasping rig (Ma et al. 2023).',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            'softgrip = softgrip_ros.cli:main',
            'fake_rig = softgrip_ros.nodes.fake_rig:main',
            'imu_driver = softgrip_ros.nodes.imu_driver:main',
            'load_cell = softgrip_ros.nodes.load_cell:main',
            'force_controller = softgrip_ros.nodes.force_controller:main',
            'stiffness_estimator = softgrip_ros.nodes.stiffness_estimator:main',
            'recorder = softgrip_ros.nodes.recorder:main',
            'trial_runner = softgrip_ros.nodes.trial_runner:main',
            'dashboard = softgrip_ros.nodes.dashboard:main',
        ],
    },
)
