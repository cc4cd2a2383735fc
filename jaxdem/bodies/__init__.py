from jaxdem.bodies.spheres import Spheres, make_spheres, GRAIN, GRID, WALL_GROUP_NAMES
from jaxdem.bodies.walls import Walls, make_walls, box_walls, cylinder_vessel, no_walls

__all__ = ["Spheres", "make_spheres", "GRAIN", "GRID", "WALL_GROUP_NAMES", "Walls", "make_walls",
           "box_walls", "cylinder_vessel", "no_walls"]
