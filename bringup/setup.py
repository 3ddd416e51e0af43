import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'piano_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'), glob('config/*.yaml')),
        (os.path.join('share', package_name, 'experiments'), glob('experiments/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Piano mover developers',
    maintainer_email='piano-mover@example.com',
    description='Bringup of the piano mover: the piano command line, the node graph runner and launcher, '
                'fault handling and recording.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'piano = piano_bringup.cli:main',
            'recorder_with_viz = piano_bringup.recording_process:main',
        ],
    },
)
