"""textile_mjx: MuJoCo/JAX deep-RL path planning for a 6-DOF textile robotic arm.

Public modules:
    scene   the MJCF cell, named ids and task constants (A, B, C, regions, Table 2 limits)
    native  native-MuJoCo references: collision queries, a mink IK path follower
    render  offscreen pictures of the cell
"""

__version__ = "0.1.0"
