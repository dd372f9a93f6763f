"""The two environments of robonet and what they stand on: designs, MJCF, terrains."""

from robonet.envs.design import ATTRIBUTES, DesignSpace, Node, RobotDesign, Slot, ant_v5_design, ant_v5_space

__all__ = ["ATTRIBUTES", "DesignSpace", "Node", "RobotDesign", "Slot", "ant_v5_design", "ant_v5_space"]
