"""Drake LeafSystems of the clearing diagram: perception, grasp selection, reachability, pushes, joint
trajectories, gravity compensation and the replay recorder."""
