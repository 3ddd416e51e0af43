from setuptools import find_packages, setup

package_name = 'piano_recorder'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/foxglove', ['foxglove/piano.json']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Piano mover developers',
    maintainer_email='piano-mover@example.com',
    description='Records the node graph to rosbag2 MCAP bags without rosbag2; repairs bags cut short.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder_node = piano_recorder.recorder_node:main',
            'bag = piano_recorder.cli:main',
        ],
    },
)
