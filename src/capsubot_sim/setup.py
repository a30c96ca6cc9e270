"""Build script of capsubot_sim (ament_python)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'capsubot_sim'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml') + glob('config/*.json')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='capsubot developers',
    maintainer_email='capsubot@example.org',
    description='Exact event-driven model of the capsule robot (paper eqs. 1-5) and a simulator node '
                'standing in for supply and robot.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sim_node = capsubot_sim.sim_node:main',
        ],
    },
)
