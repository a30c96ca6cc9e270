"""Build script of capsubot_driver (ament_python)."""
from setuptools import find_packages, setup

PACKAGE = 'capsubot_driver'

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
    description='Driver node: PWM command to the 1 ms voltage schedule of a programmable supply, over SCPI '
                '(PyVISA) or to the simulator.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'driver_node = capsubot_driver.driver_node:main',
        ],
    },
)
