"""The five demonstrators of the paper (RND, STR, ZZ, SEQ, EXP) and the registry for plug-ins."""

from lfo_sim.experts.base import Expert
from lfo_sim.experts.explorer import SmartExplorer
from lfo_sim.experts.fixed_sequence import FixedSequence, fixed_sequence
from lfo_sim.experts.registry import EXPERTS, expert_class, expert_names, make_expert, register_expert
from lfo_sim.experts.smart_random import SmartRandom
from lfo_sim.experts.straight_line import SmartStraightLine
from lfo_sim.experts.zigzag import ZigZag

__all__ = [
    "EXPERTS",
    "Expert",
    "FixedSequence",
    "SmartExplorer",
    "SmartRandom",
    "SmartStraightLine",
    "ZigZag",
    "expert_class",
    "expert_names",
    "fixed_sequence",
    "make_expert",
    "register_expert",
]
