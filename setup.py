"""Packaging of uam_impedance: one ament_python package, two Python packages.

Works both with ``pip install .`` (a plain venv, no ROS tooling) and with
``colcon build [--symlink-install]``; in both cases ``ros2 run uam_impedance
<node>`` resolves ``<prefix>/lib/uam_impedance/<node>`` through the ament
index, which is checked by test/test_packaging.py.
"""
import os
import shutil
from glob import glob

from setuptools import find_packages, setup
from setuptools.command.build_py import build_py

PACKAGE = 'uam_impedance'
HERE = os.path.dirname(os.path.abspath(__file__))

# ROS nodes. ros2run executes <prefix>/lib/uam_impedance/<node>, and the two
# installers put console scripts in different places: colcon (setup.py
# install/develop, honouring setup.cfg) in <prefix>/lib/uam_impedance, pip in
# <prefix>/bin (pip ignores setup.cfg's install_scripts and writes console
# scripts itself from the wheel's entry points). So each node is a console
# script named uam-<node> (which gets a correct interpreter shebang from
# either installer), plus a small /bin/sh file resource/ros2run/<node>,
# installed as a data file into lib/uam_impedance, that execs uam-<node> from
# its own directory (colcon) or from ../../bin (pip). The two never write the
# same file, so neither installer can overwrite the other's, and no code here
# guesses which installer is running.
NODES = {
    'plant': 'uam_sim.ros.plant_node:main',
    'planner': 'uam_control.ros.planner_node:main',
    'observer': 'uam_control.ros.observer_node:main',
    'controller': 'uam_control.ros.controller_node:main',
    'composed': 'uam_sim.ros.composed:main',
    'recorder': 'uam_control.ros.recorder:main',
}
# Command-line tools (on PATH after pip install; in lib/uam_impedance under colcon).
TOOLS = {
    'uam-case': 'uam_control.tools.launcher:main',
    'uam-replay': 'uam_control.ros.replay:main',
    'uam-analyze': 'uam_control.tools.analyze:main',
    'uam-study': 'uam_sim.study.cli:main',
    'uam-bench': 'uam_sim.study.bench:main',
}

INSTALL_REQUIRES = [
    'numpy>=1.24',
    'scipy>=1.10',
    'pyyaml>=6.0',
    'mcap>=1.1',
    'mcap-ros2-support>=0.5',
    'matplotlib>=3.6',
    'numba>=0.60',               # compiled per-tick kernels (docs/decisions.md)
    'dask[distributed]>=2024.1', # uam-study on a LocalCluster or an existing cluster
    'mujoco>=4.0',               # the MuJoCo plant, engine:=mujoco (docs/decisions.md §25; 4.0.1 tested)
    'ros-jazzy-rclpy[fastrtps]>=7.1',
    'ros-jazzy-common-interfaces>=5.3',
]
EXTRAS_REQUIRE = {
    'test': [
        'pytest>=7.0',
        'pytest-timeout>=2.1',  # pytest.ini: a hung ROS test fails instead of hanging CI
        'hypothesis>=6.0',
        # test_layers: the layer contracts of .importlinter (docs/decisions.md)
        'import-linter>=2.0',
        'rosbags>=0.9',
        # Only for test_packaging's colcon build check; pure Python, ~7 s.
        'colcon-common-extensions>=0.3',
    ],
}


def _files(pattern):
    """Files matching ``pattern`` relative to this directory, sorted.

    data_files wants paths relative to setup.py; a missing folder gives [].
    """
    return sorted(p for p in glob(pattern, root_dir=HERE)
                  if os.path.isfile(os.path.join(HERE, p)))


def _data_files():
    entries = [
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', _files('config/*.yaml')),
        ('share/' + PACKAGE + '/urdf', _files('urdf/*')),
        ('lib/' + PACKAGE, ['resource/ros2run/' + node for node in NODES]),
    ]
    return [(dest, files) for dest, files in entries if files]


class CleanBuildPy(build_py):
    """build_py into an emptied build directory.

    pip builds in the source tree and setuptools never prunes build/lib, so a
    module deleted or renamed in the tree would otherwise live on in every
    later wheel (checked here: it does).
    """

    def run(self):
        build_lib = os.path.abspath(self.build_lib)
        if os.path.isdir(build_lib) and os.path.commonpath([HERE, build_lib]) != build_lib:
            shutil.rmtree(build_lib)
        super().run()


setup(
    name=PACKAGE,
    version='0.1.0',
    description='Impedance control of a UAM arm (FONTSM + disturbance observer), ROS 2 Jazzy',
    long_description=__doc__,
    maintainer='uam_impedance maintainers',
    maintainer_email='uam-impedance@example.com',
    license='Apache-2.0',
    python_requires='>=3.10',
    packages=find_packages(
        where=HERE,
        include=['uam_control', 'uam_control.*', 'uam_sim', 'uam_sim.*']),
    data_files=_data_files(),
    install_requires=INSTALL_REQUIRES,
    extras_require=EXTRAS_REQUIRE,
    zip_safe=False,
    cmdclass={'build_py': CleanBuildPy},
    entry_points={
        'console_scripts': (
            [f'uam-{node} = {target}' for node, target in NODES.items()]
            + [f'{tool} = {target}' for tool, target in TOOLS.items()]),
    },
)
