from glob import glob

from setuptools import find_packages, setup

package_name = 'wmr_planner'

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
    description='Obstacle-avoidant SLSQP trajectory planner (eq. 7-10): library, node, CLI.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'planner_node = wmr_planner.planner_node:main',
            'plan = wmr_planner.plan:main',
        ],
    },
)
