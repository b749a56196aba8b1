from glob import glob

from setuptools import find_packages, setup

package_name = 'relacc_analyzer'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    package_data={package_name: ['grades/*.yaml']},
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='relacc maintainers',
    maintainer_email='maintainers@relacc.dev',
    description='Navigation errors against a reference, recorded into MCAP; Allan deviations, impact ratios (eq. 20), RMSE tables and figures',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'relacc-report = relacc_analyzer.report:main',
            'analyzer_node = relacc_analyzer.analyzer_node:main',
            'relacc-experiment = relacc_analyzer.experiment.cli:main',
            'relacc-sweep = relacc_analyzer.sweep.cli:main',
            'relacc-select = relacc_analyzer.selection.cli:main',
            'relacc-solve = relacc_analyzer.solve:main',
            'live_monitor_node = relacc_analyzer.live_monitor_node:main'
        ],
    },
)
