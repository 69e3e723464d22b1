"""Learning: training from bags (``training``), the online stepper the learner node runs (``online``), Table 1
(``experiments``) and the closed loop in which a learned model drives a world (``closed_loop``). Pure Python."""
