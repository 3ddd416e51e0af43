from setuptools import find_packages, setup

package_name = 'piano_driver'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Piano mover developers',
    maintainer_email='piano-mover@example.com',
    description="Robot driver in the simulator's place: the piano contract on one side, per-corner "
                "wrenches, odometry (or TF) and laser scans on the other.",
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'driver_node = piano_driver.driver_node:main',
        ],
    },
)
