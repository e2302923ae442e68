from glob import glob
import os

from setuptools import find_packages
from setuptools import setup

package_name = 'orientation_controller'

setup(
    name=package_name,
    version='0.6.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'), glob('config/*.yaml')),
        (os.path.join('share', package_name, 'launch'), glob('launch/*.launch.xml')),
    ],
    install_requires=['setuptools', 'numpy'],
    zip_safe=True,
    maintainer='Orientationcontroller maintainers',
    maintainer_email='maintainers@users.noreply.orientationcontroller.example',
    description=(
        'Orientation feedback controller using the angle-axis (log-map) law '
        'w = w_d + K eps, with a mock plant and a launch-free test harness.'
    ),
    license='Apache-2.0',
    extras_require={
        'test': ['pytest', 'scipy', 'hypothesis'],
    },
    entry_points={
        'console_scripts': [
            'orientation_controller = orientation_controller.controller_node:main',
            'managed_orientation_controller = '
            'orientation_controller.managed_controller_node:main',
            'mock_plant = orientation_controller.mock_plant_node:main',
        ],
    },
)
