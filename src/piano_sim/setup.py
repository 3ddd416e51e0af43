import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'piano_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'worlds'), glob('worlds/*.yaml')),
        (os.path.join('share', package_name, 'worlds', 'maps'), glob('worlds/maps/*')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Piano mover developers',
    maintainer_email='piano-mover@example.com',
    description="Simulator of the piano mover's world: rigid rectangle physics, swept collision, "
                "corner range sensors.",
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sim_node = piano_sim.sim_node:main',
            'viz_node = piano_sim.viz_node:main',
        ],
    },
)
