"""Motion: reachability of grasps and the joint paths that execute them."""
