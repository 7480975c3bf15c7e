"""Policies: the decision loops that turn perception into robot actions (no transport in here).

- :mod:`ltodo.policy.ports`: what a policy talks through (camera, perception, topology, robot, a
  decision log) and the plain data that crosses them;
- :mod:`ltodo.policy.actions`: the primitives, as data;
- :mod:`ltodo.policy.camera_model`, :mod:`ltodo.policy.grasp_planning`: pixels to grasp poses;
- :mod:`ltodo.policy.base`: the policy family (base class, registry, episode spec and report);
- :mod:`ltodo.policy.untangle`: appendix Figure 8; :mod:`ltodo.policy.motion_check`: a smoke test.
- :mod:`ltodo.policy.demo_params`, :mod:`ltodo.policy.demo`: learning from one demonstration (7.4):
  pixels against a trace and back, the demo file, mapping a demo onto a new trace (no robot task yet).

Bring your own policy: subclass :class:`~ltodo.policy.base.Policy`, give it a ``task`` name,
decorate it with :func:`~ltodo.policy.base.register` and import it from :func:`ltodo.policy.base.make`.
"""
