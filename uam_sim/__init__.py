"""The plant side: the simulated arm (and aircraft), its engines, the batch runner and the studies."""

import uam_control  # noqa: F401  (numpy's CPU dispatch, set before numpy: uam_control/__init__.py)

#: The plant's engines: the built-in equations (:class:`uam_sim.engine.BuiltinEngine`),
#: MuJoCo's dynamics (:class:`uam_sim.mujoco_engine.MujocoEngine`, docs/decisions.md §25), both
#: with the base hovering, or the whole aircraft in MuJoCo: the arm under a quadrotor flown
#: by its flight controller, in the wind (:class:`uam_sim.uam_engine.UamEngine`, §30).
ENGINES = ('builtin', 'mujoco', 'uam')

