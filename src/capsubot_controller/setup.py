"""Build script of capsubot_controller (ament_python)."""
from setuptools import find_packages, setup

PACKAGE = 'capsubot_controller'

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
    description='Lookup map of the steady-state velocity V(T, tau) and the controller node that steers the '
                'capsule by it.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'controller_node = capsubot_controller.controller_node:main',
        ],
    },
)
