"""cocoa-db: IK, grasp, reachability and inverse-reachability databases, runtime queries and a
simulated fieldbus controller for the CoCoA mobile manipulator and any URDF arm."""

__version__ = "0.1.0"
