"""The nodes' parameters from one source: the schemas in config/parameters/<node>.yaml.

- :mod:`~fivebar_ros.parameters.schema`: load a node's schema, check values against it (type,
  finite, bounds, one_of, sizes, the package's validators, the cross-field rules);
- :mod:`~fivebar_ros.parameters.rules`: the ``fivebar_ros::`` validators and the cross-field rules;
- :mod:`~fivebar_ros.parameters.docgen`: write config/params.yaml and docs/parameters.md from the
  schemas (``python -m fivebar_ros.parameters.docgen``; ``--check`` fails when they are stale).

ROS-free; fivebar_ros/nodes/params.py declares the parameters with descriptors built from the
schema and validates every set with :meth:`NodeSchema.check`.
"""

from fivebar_ros.parameters.schema import NODES, NodeSchema, ParamSpec, check, load, load_all

__all__ = ["NODES", "NodeSchema", "ParamSpec", "check", "load", "load_all"]
