"""Planners on a trained HAC hierarchy, one file each, behind one contract (``planners.base``).

``PLANNERS`` maps the config name (``planner=vanilla|rrt|prm``) to the class.
"""

from planners.prm import BufferPRM
from planners.rrt import HACRRT
from planners.vanilla import VanillaHAC

PLANNERS = {"vanilla": VanillaHAC, "rrt": HACRRT, "prm": BufferPRM}
