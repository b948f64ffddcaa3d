# Copyright 2026 The ipss_ros Authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""ament_python packaging of ipss_ros (also used by ``pip install -e .`` for the venv)."""

from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'ipss_ros'

# One line per executable: ``<name> = <module>:<function>``. colcon installs each one as
# lib/ipss_ros/<name> (``ros2 run ipss_ros <name>``); pip puts it in the venv's bin/.
CONSOLE_SCRIPTS = [
    'ipss_driver = ipss_ros.nodes.ipss_driver:main',
    'ipss_driver_managed = ipss_ros.nodes.ipss_driver:main_managed',
    'relay = ipss_ros.nodes.relay:main',
    'truth_sim = ipss_ros.nodes.truth_sim:main',
    'sun_mag_attitude = ipss_ros.nodes.sun_mag_attitude:main',
    'sun_mag_attitude_managed = ipss_ros.nodes.sun_mag_attitude:main_managed',
    'bag_recorder = ipss_ros.nodes.bag_recorder:main',
    'bag_player = ipss_ros.nodes.bag_player:main',
    'bag_recover = ipss_ros.tools.bag_recover:main',
    'bag_process = ipss_ros.tools.bag_process:main',
    'evaluate = ipss_ros.tools.evaluate:main',
    'csv_import = ipss_ros.tools.csv_import:main',
    'error_budget = ipss_ros.tools.error_budget:main',
    'campaign = ipss_ros.tools.campaign:main',
]


def _tree(root: str, dest_root: str) -> list[tuple[str, list[str]]]:
    """Every file under ``root`` as ``data_files`` entries that keep the sub-directories."""
    entries: dict[str, list[str]] = {}
    for path in sorted(glob(os.path.join(root, '**', '*'), recursive=True)):
        if os.path.isfile(path) and '__pycache__' not in path.split(os.sep):
            rel_dir = os.path.relpath(os.path.dirname(path), root)
            dest = dest_root if rel_dir == '.' else os.path.join(dest_root, rel_dir)
            entries.setdefault(dest, []).append(path)
    return sorted(entries.items())


data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
    ('share/' + package_name, ['package.xml', 'README.md', 'LICENSE']),
]
config_files = sorted(glob('config/*.yaml'))
if config_files:
    data_files.append(('share/' + package_name + '/config', config_files))
data_files += _tree('bags', 'share/' + package_name + '/bags')

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench', 'bench.*']),
    # the TOMS reflectivity maps (ipss_ros/data/albedo/README.md), installed beside the modules
    # (site-packages/ipss_ros/data/albedo) in a pip or colcon install
    package_data={package_name: ['data/albedo/*.npz', 'data/albedo/README.md']},
    data_files=data_files,
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ipss_ros maintainers',
    maintainer_email='ipss-ros@example.com',
    description=(
        'Integrated Panoramic Sun Sensor (IPSS) of the Q-SAT satellite for ROS 2 Jazzy: '
        'cell model, sun-vector estimators and the ipss_driver node.'
    ),
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    tests_require=['pytest'],
    entry_points={'console_scripts': CONSOLE_SCRIPTS},
)
