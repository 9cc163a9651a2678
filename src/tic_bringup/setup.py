from setuptools import find_packages, setup

package_name = 'tic_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', ['config/fastdds_large_data.xml',
                                               'config/fastdds_large_data_network.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='TIC hand maintainers',
    maintainer_email='maintainers@tic-hand.org',
    description=('The TIC hand graph: launch, command line, rollout executor, learner node and the'
                 ' episodic learning loop they share (the experiment runner: tic_experiment).'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'interface_probe = tic_bringup.interface_check:probe_main',
            'interface_echo = tic_bringup.interface_check:echo_main',
            'rollout_executor = tic_bringup.executor_node:main',
            'learner = tic_bringup.learner_node:main',
            'watch = tic_bringup.watch:main',
        ],
    },
)
