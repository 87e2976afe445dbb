from setuptools import find_packages, setup

package_name = 'wmr_perception'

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
    maintainer='WMR maintainers',
    maintainer_email='wmr@example.com',
    description='Circle obstacles tracked from 2-D scans (obstacle_tracker).',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'obstacle_tracker = wmr_perception.tracker_node:main',
        ],
    },
)
