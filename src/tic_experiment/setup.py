from setuptools import find_packages, setup

package_name = 'tic_experiment'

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
    description=("The paper's experiment, run above the graph (tic_bringup): trial plan, runner and"
                 ' its backends, statistics, report, sensitivity band, slip calibration, gain sweep.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'experiment = tic_experiment.experiment:main',
            'slip_calibration = tic_experiment.slip_calibration:main',
            'gain_sweep = tic_experiment.gain_sweep:main',
            'slip_samples = tic_experiment.slip_calibration_rig:main',
            'transfer = tic_experiment.transfer:main',
        ],
    },
)
