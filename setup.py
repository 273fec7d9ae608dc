"""ament_python build of tyre_node: pip-installable and colcon-buildable.

`requirements.txt` pins the exact versions that `make` installs (the one pin set). Here the runtime
dependencies are compatible ranges, so that `pip install .` resolves against a user's environment:
`>=X.Y,<X+1` for the Python libraries; `~=X.Y.Z` (the same minor series) for the ROS 2 wheels,
because their minor version moves with the ROS distribution (Jazzy's rclpy is 7.1.x, Kilted's 9.x)
and the wheels of two distributions do not mix. In a ROS workspace the ROS packages come from
package.xml instead (rosdep keys there). The version is package.xml's.
"""
import os
import xml.etree.ElementTree as ET

from setuptools import find_packages, setup

PACKAGE = "tyre_node"
_PACKAGE_XML = os.path.join(os.path.dirname(os.path.abspath(__file__)), "package.xml")
VERSION = ET.parse(_PACKAGE_XML).findtext("version")  # noqa: S314 — the package's own manifest, not input

INSTALL_REQUIRES = [
    # ROS 2 Jazzy client library and the message packages the code imports
    "ros-rclpy[fastrtps]~=7.1.6",
    "ros-builtin-interfaces~=2.0.3",
    "ros-rcl-interfaces~=2.0.3",
    "ros-rosgraph-msgs~=2.0.3",
    "ros-std-msgs~=5.3.6",
    "ros-geometry-msgs~=5.3.6",
    "ros-sensor-msgs~=5.3.6",
    "ros-diagnostic-msgs~=5.3.6",
    # numerics and learning
    "numpy>=2.4,<3",
    "numba>=0.68.1,<0.69",  # 0.x minor releases change what they compile
    "scipy>=1.17,<2",
    "torch>=2.15,<3",
    "safetensors>=0.8,<1",
    # recording (zstandard and lz4 are mcap's chunk compressions, record.compression)
    "mcap>=1.6,<2",
    "mcap-ros2-support>=0.6,<1",
    "zstandard>=0.25,<1",
    "lz4>=4.4,<5",
    "rosbags>=0.11.9,<0.12",  # bag type store, RIHS01, QoS, CDR size; 0.x minor releases change its API
    "pyyaml>=6.0,<7",
    # user-facing output
    "tqdm>=4.70,<5",
    "matplotlib>=3.11,<4",
]
TESTS_REQUIRE = [
    "pytest>=9.2,<10",
    "pytest-timeout>=2.4,<3",
    "hypothesis>=6.170,<7",
    "psutil>=7.2,<8",
]
LINT_REQUIRE = [  # `make lint`; a new ruff minor release adds rules, so it is held to 0.17
    "ruff>=0.17.5,<0.18",
    "mypy>=2.4.1,<2.5",
    "types-PyYAML>=6.0.12,<7",
    "types-tqdm>=4.70,<5",
]


def share_tree(folder: str) -> list[tuple[str, list[str]]]:
    """data_files entries installing every file below `folder` into share/tyre_node/, keeping the tree."""
    entries = []
    for directory, _, files in sorted(os.walk(folder)):
        paths = [os.path.join(directory, f) for f in sorted(files)]
        if paths:
            entries.append((f"share/{PACKAGE}/{directory}", paths))
    return entries


setup(
    name=PACKAGE,
    version=VERSION,
    packages=find_packages(exclude=["test", "test.*", "bench"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        *share_tree("config"),
        *share_tree("msg_defs"),
    ],
    install_requires=INSTALL_REQUIRES,
    extras_require={"test": TESTS_REQUIRE, "lint": LINT_REQUIRE},
    zip_safe=True,
    maintainer="tyre_node developers",
    description="Magic Formula, brush and learned-fusion tyre forces over ROS 2 topics",
    license="BSD-3-Clause",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "tyre = tyre_node.cli.main:main",
            "tyre_node = tyre_node.cli.main:node_main",
        ],
    },
)
