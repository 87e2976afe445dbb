from glob import glob

from setuptools import find_packages, setup

package_name = 'wmr_etc_controller'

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
    maintainer='WMR maintainers',
    maintainer_email='wmr@example.com',
    description='Adaptive event-triggered optimal controller with CBF lane keeping; MCAP bags.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'controller_node = wmr_etc_controller.controller_node:main',
        ],
    },
)
