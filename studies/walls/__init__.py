"""Cubes trapped against the workspace's edges: the walls counted in E_obst (our variant of Eq. 5) and a
pusher that may reach past the edges; README.md gives the answer."""

CONFIGS = ("study_walls", "study_wall_reach")
