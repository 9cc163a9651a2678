from glob import glob

from setuptools import find_packages, setup

package_name = 'tic_hand_driver'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='TIC hand maintainers',
    maintainer_email='maintainers@tic-hand.org',
    description=('Simulated hand (honest friction physics, FSR and camera models) and the'
                 ' Openbionics ADA hand + FSR board driver.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sim_hand = tic_hand_driver.sim_node:main',
            'hand_driver = tic_hand_driver.driver_node:main',
            'fsr_calibrate = tic_hand_driver.fsr_calibrate:main',
        ],
    },
)
