from setuptools import find_packages, setup

package_name = 'piano_mujoco'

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
    description='MuJoCo stand-in for the robots: the object as a rigid body pushed at its corners, '
                'behind standard ROS topics (wrenches in; odometry, TF, laser scans out).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'mujoco_node = piano_mujoco.mujoco_node:main',
        ],
    },
)
