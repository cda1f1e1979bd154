"""fivebar_ros: ROS 2 nodes and a ROS-free core for a rolling 5R closed-chain robot.

This module must stay importable without ROS: it never imports rclpy or fivebar_ros.msg.
"""

from pkgutil import extend_path

# The generated interfaces (fivebar_ros.msg) exist only in the colcon install tree. When the source
# tree's fivebar_ros/ comes first on sys.path (python -c / python -m from the repo root), extending
# __path__ with every fivebar_ros/ directory on sys.path still finds them.
__path__ = extend_path(__path__, __name__)

from fivebar_ros.resources import config_dir  # noqa: E402

__all__ = ["config_dir"]
