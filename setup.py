"""pip packaging of the ROS-free core of fivebar_ros (``pip install .``, no ROS needed).

The ROS nodes (fivebar_ros.nodes) need rclpy and the generated fivebar_ros.msg, and are left out;
colcon (CMakeLists.txt) installs the full package. The data files in config/ are copied into the
wheel as fivebar_ros/_config/ (config/parameters/*.yaml as _config/parameters/, msg/*.msg as _config/msg/), where fivebar_ros.resources.config_dir() finds them.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import find_packages, setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
CONFIG_PATTERNS = ("*.yaml", "*.yml", "*.urdf", "*.dbc")


class BuildPyWithConfig(build_py):
    """build_py that also copies config/ data files into <build_lib>/fivebar_ros/_config/."""

    def run(self) -> None:
        super().run()
        src = HERE / "config"
        dst = Path(self.build_lib) / "fivebar_ros" / "_config"
        if dst.exists():
            shutil.rmtree(dst)
        dst.mkdir(parents=True)
        for pattern in CONFIG_PATTERNS:
            for path in sorted(src.glob(pattern)):
                shutil.copy2(path, dst / path.name)
        # the node parameter schemas (fivebar_ros.parameters reads config/parameters/<node>.yaml)
        (dst / "parameters").mkdir()
        for path in sorted((src / "parameters").glob("*.yaml")):
            shutil.copy2(path, dst / "parameters" / path.name)
        # the .msg definitions, for the bag tools (fivebar-plot registers them with rosbags)
        (dst / "msg").mkdir()
        for path in sorted((HERE / "msg").glob("*.msg")):
            shutil.copy2(path, dst / "msg" / path.name)


setup(
    packages=find_packages(
        include=["fivebar_ros", "fivebar_ros.*"],
        exclude=["fivebar_ros.nodes", "fivebar_ros.nodes.*", "fivebar_ros.msg", "fivebar_ros.msg.*"],
    ),
    cmdclass={"build_py": BuildPyWithConfig},
)
