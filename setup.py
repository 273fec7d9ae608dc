"""ament_python build of tyre_node: pip-installable and colcon-buildable.

Dependencies are pinned in requirements.txt (the one place); in a ROS workspace the ROS
packages come from package.xml instead.
"""
import os

from setuptools import find_packages, setup

PACKAGE = "tyre_node"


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
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        *share_tree("config"),
        *share_tree("msg_defs"),
    ],
    install_requires=["setuptools", "scipy>=1.17,<2"],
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
