from setuptools import find_packages, setup

package_name = 'piano_gym'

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
    description="Gymnasium and PettingZoo environments of the piano mover's simulator core, for other "
                "learners.",
    license='Apache-2.0',
    # No console scripts and no gymnasium plugin group: Gymnasium 1.x no longer loads the
    # `gymnasium.envs` entry points, so `import piano_gym` registers piano/PianoMover-v0.
)
