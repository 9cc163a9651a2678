from setuptools import find_packages, setup

package_name = 'tic_common'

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
    maintainer='TIC hand maintainers',
    maintainer_email='maintainers@tic-hand.org',
    description='What every TIC node process shares: start-up and shut-down (one-line errors, SIGTERM).',
    license='Apache-2.0',
    entry_points={'console_scripts': []},
)
