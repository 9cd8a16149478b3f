"""Packaging for reach_ca (ROS 2 ament_python; also an ordinary pip-installable package).

Executables go to lib/reach_ca (see setup.cfg), where `ros2 run reach_ca <node>` looks for them.
"""
from glob import glob

from setuptools import find_packages, setup

package_name = 'reach_ca'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + package_name + '/config/scenarios', sorted(glob('config/scenarios/*.yaml'))),
        ('share/' + package_name + '/config/vehicles', sorted(glob('config/vehicles/*.yaml'))),
        ('share/' + package_name + '/config/sros2', sorted(glob('config/sros2/*.xml'))),
        ('share/' + package_name + '/config/fleets', sorted(glob('config/fleets/*.yaml'))),
        ('share/' + package_name + '/config/static', sorted(glob('config/static/*.yaml'))),
    ],
    python_requires='>=3.10',
    install_requires=[
        'numpy',
        'scipy',
        'cvxpy>=1.5',
        'clarabel',
        'pyyaml',
        'matplotlib',
    ],
    extras_require={
        'test': ['pytest', 'hypothesis', 'ruff'],
        'bench': ['ellipsoidal-toolbox', 'qoco', 'ecos', 'pyrvo'],
        # The encounter campaign's engine and progress bar (docs/campaign.md). An extra, not
        # install_requires: package.xml does not declare them (every install_requires needs its
        # rosdep key there) and the campaign is an optional command; without them only
        # `reach-ca campaign --workers 0` runs, and the rest says how to install them. `cma`
        # (CMA-ES) is `reach-ca falsify --method cma`'s optimiser.
        'campaign': ['dask[distributed]', 'tqdm', 'cma'],
        # Recorded flights (docs/recording.md): `reach-ca demo --record` and `reach-ca replay`
        # read and write rosbag2 bags with rosbags (pure Python, Apache-2.0). An extra for the
        # same reason as the campaign's: no rosdep key for it, and the nodes never need it.
        'record': ['rosbags>=0.10'],
        # Flight logs (docs/levels.md): `reach-ca identify` and `model-check` read PX4 ULog files
        # with pyulog (pure Python, BSD-3). An extra for the same reason: package.xml has no
        # rosdep key for pyulog, and only the .ulg reader needs it (ulog2csv CSV files and
        # rosbag2 recordings are read without it).
        'logs': ['pyulog>=1.0'],
        # rotorpy, an independent multirotor simulator with rotor aerodynamics: the logs the
        # identification is measured on (test_identify_rotorpy.py) and the independent plant
        # (reach_ca/core/sim/rotorpy_plant.py, `plant: rotorpy`); their tests skip without it.
        # No rosdep key either.
        'rotorpy': ['rotorpy>=2.0'],
        # The design program's generated solver (`design: solver: generated`, docs/math.md section
        # 6): qocogen (QOCO's code generator, pure Python, BSD-3) writes C for the program's
        # structure, which the machine's C compiler builds. An extra for the same reason as the
        # others: no rosdep key, and without it the avoider runs on Clarabel and says so once.
        'codegen': ['qocogen>=0.1.9'],
    },
    tests_require=['pytest'],
    zip_safe=True,
    maintainer='reach_ca maintainers',
    maintainer_email='maintainer@example.com',
    description='Reachability-based UAV collision avoidance: control-set tubes for ROS 2.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'avoider = reach_ca.nodes.avoider:main',
            'sim = reach_ca.nodes.sim:main',
            'mpc = reach_ca.nodes.mpc:main',
            'reach-ca = reach_ca.commands.cli:main',
        ],
    },
)
