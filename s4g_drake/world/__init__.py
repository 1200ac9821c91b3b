"""The simulated world: the workcell and its config, the arm and the hand, the objects, settled clutter
scenes, the noisy head camera, and the Meshcat replay of a run.

Submodules are imported where they are used, so ``import s4g_drake.world.gripper`` loads no simulator.
"""
