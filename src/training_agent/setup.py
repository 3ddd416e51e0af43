from setuptools import find_packages, setup

package_name = 'training_agent'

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
    description='Training agent of the piano mover: TD(0) learning of the route over the x-y grid.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'training_node = training_agent.training_node:main',
        ],
    },
)
