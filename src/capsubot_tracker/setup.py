"""Build script of capsubot_tracker (ament_python)."""
from setuptools import find_packages, setup

PACKAGE = 'capsubot_tracker'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='capsubot developers',
    maintainer_email='capsubot@example.org',
    description='Camera tracking of the housing and core ArUco markers along the rail (metres), '
                'from ROS images, cameras and video files, and a simulated camera that renders them.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'tracker_node = capsubot_tracker.tracker_node:main',
            'camera_sim_node = capsubot_tracker.camera_sim_node:main',
        ],
    },
)
