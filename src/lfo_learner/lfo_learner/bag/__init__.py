"""Bags without ROS: rosbag2-compatible MCAP writing, reading, crash recovery and ``lfo bag info``.

* :class:`lfo_learner.bag.writer.BagWriter` writes what ``ros2 bag record -s mcap`` writes, from raw CDR;
* :class:`lfo_learner.bag.reader.BagReader` reads .mcap files and rosbag2 directories (mcap or sqlite3);
* :func:`lfo_learner.bag.recover.recover` rebuilds a file whose recorder was killed;
* :mod:`lfo_learner.bag.errors` holds the typed errors every damaged input ends in;
* :mod:`lfo_learner.bag.msgdefs` finds message definitions and type hashes, and reads single fields.

Import from the submodules (this package imports nothing, so ``lfo_learner.bag.errors`` stays cheap).
"""
