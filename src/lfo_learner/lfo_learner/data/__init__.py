"""Data: what a bag means to the learner. Pure Python/numpy, no rclpy.

* :mod:`~lfo_learner.data.traces`: the :class:`Trace` every model learns from (x_t, y_t, and the Oracle's data);
* :mod:`~lfo_learner.data.spec`: feature specs, the data files that turn messages into features and actions;
* :mod:`~lfo_learner.data.dataset`: bags → traces through a spec (and synthetic bags back, for tests);
* :mod:`~lfo_learner.data.synthetic`: traces sampled from a known LfODBN, ground truth for EM tests;
* :mod:`~lfo_learner.data.errors`: how a spec or a stream can be wrong.
"""
