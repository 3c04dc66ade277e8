"""textile_mjx: MuJoCo/JAX deep-RL path planning for a 6-DOF textile robotic arm.

Public modules:
    scene   the MJCF cell, named ids and task constants (A, B, C, regions, Table 2 limits)
    native  native-MuJoCo references: collision queries, a mink IK path follower
    render  offscreen pictures of the cell
    envs, ik, costs, clearance   the batched environment and its pieces
    agents, optim, experiments, train   trainers, optimizers, the twelve experiments, the runner

``textile_mjx.load_policy(path)`` loads a trained policy (:func:`textile_mjx.train.load_policy`).
"""

__version__ = "0.1.0"


def __getattr__(name):
    if name == "load_policy":
        from textile_mjx.train import load_policy

        return load_policy
    raise AttributeError(f"module 'textile_mjx' has no attribute {name!r}")
