"""Planners a roboticist would use instead of a learnt policy, scored like the policies.

* :mod:`.straight`: straight-line IK (the paper's "traditional" method: the TCP steps straight
  at B, the IK keeps the tool vertical-down, the obstacles are ignored) and its hand-made
  variant, a via-point polyline over the obstacles;
* :mod:`.trajopt`: gradient-based trajectory optimisation of the path on the MIEGO objective
  F(X) (Eq 25) through the env's differentiable IK, kinematics and clearance, batched over
  spool positions and initial guesses;
* :mod:`.rrt`: RRT-Connect from OMPL in joint space, with native MuJoCo collision checking on
  the real geoms and shortcutting (needs the ``baselines`` extra: ``pip install
  textile_mjx[baselines]``); its goal configuration (the collision-free closed-form IK branch
  at B) and input checks live in :mod:`.joint_space`, which needs no OMPL.

Every planner's output runs through the same env and metrics as a policy
(:func:`textile_mjx.evaluate.rollout_actions` for action plans, the joint-path metrics of
:mod:`textile_mjx.evaluate` for joint paths), on the same held-out spool positions and start
states. ``rrt`` is not imported here, so the other two work without OMPL.
"""

from textile_mjx.baselines.straight import (
    BaselineInputError,
    straight_line_policy,
    via_point_plan,
    via_point_plans,
)

__all__ = ["BaselineInputError", "straight_line_policy", "via_point_plan", "via_point_plans"]
