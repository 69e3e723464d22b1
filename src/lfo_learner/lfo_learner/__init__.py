"""lfo_learner: traces from bags, LfODBN / IOHMM by EM and the baselines, the recorder, player and learner
nodes, and the ``lfo`` command line. The learner never imports the simulator: it learns from bags and topics.
"""

__version__ = "0.1.0"
