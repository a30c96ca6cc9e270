"""Build script of capsubot_bag (ament_python)."""
from setuptools import find_packages, setup

PACKAGE = 'capsubot_bag'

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
    description='Recording of every topic to rosbag2 MCAP, replay, and analysis of recordings (paper sect. 7).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder = capsubot_bag.recorder_node:main',
            'player = capsubot_bag.player_node:main',
        ],
    },
)
