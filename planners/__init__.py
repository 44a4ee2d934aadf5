"""Planners on a trained HAC hierarchy, one file each, behind one contract (``planners.base``).

``PLANNERS`` maps the config name (``planner=vanilla|rrt|rrt_connect|prm``) to the class.
"""

from planners.prm import BufferPRM
from planners.rrt import HACRRT
from planners.rrt_connect import HACRRTConnect
from planners.vanilla import VanillaHAC

PLANNERS = {"vanilla": VanillaHAC, "rrt": HACRRT, "rrt_connect": HACRRTConnect, "prm": BufferPRM}
