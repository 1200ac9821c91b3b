"""Drake LeafSystems of the clearing diagram: perception, grasp selection, reachability, pushes, joint
trajectories, gravity compensation and the replay recorder.

Each system has Drake's accessors for its ports, `get_<name>_input_port()` and `get_<name>_output_port()`.
An abstract port carrying a Python value is declared with a default of its type and type-checked where
the system reads it (`ports.eval_as`): pydrake itself checks only values of bound C++ types.
"""
