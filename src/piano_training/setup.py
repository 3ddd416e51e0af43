from setuptools import find_packages, setup

package_name = 'piano_training'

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
    description="The piano mover's training library, without ROS: run options, in-process trainer, fused "
                "compiled loops, tables, experiments, OMPL yardstick, pictures.",
    license='Apache-2.0',
)
