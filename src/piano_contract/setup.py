from setuptools import find_packages, setup

package_name = 'piano_contract'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', ['config/fastdds_profile.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Piano mover developers',
    maintainer_email='piano-mover@example.com',
    description="The piano mover's contract in Python: topic names, QoS profiles, encodings of the "
                "piano_interfaces messages, node plumbing.",
    license='Apache-2.0',
    entry_points={
        'console_scripts': [

        ],
    },
)
