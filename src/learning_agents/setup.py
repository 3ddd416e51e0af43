from setuptools import find_packages, setup

package_name = 'learning_agents'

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
    description='Corner learning agents of the piano mover: Q-learning of obstacle avoidance.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'corner_node = learning_agents.corner_node:main',
        ],
    },
)
