"""Build script of capsubot_calibration (ament_python)."""
from setuptools import find_packages, setup

PACKAGE = 'capsubot_calibration'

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
    description='Sweep experiments, identification of the model from measured velocities, and velocity '
                'maps from a model or from measurements.',
    license='Apache-2.0',
)
