"""Build script of capsubot_common (ament_python)."""
from setuptools import find_packages, setup

PACKAGE = 'capsubot_common'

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
    description='The one node contract: parameter tables, topics table, run_node, lifecycle.',
    license='Apache-2.0',
)
