"""The lfo ROS 2 contract.

Everything that crosses a process boundary in lfo is spelled here and only here: topic names and message
types (:mod:`lfo_msgs_py.contract`), QoS profiles (:mod:`lfo_msgs_py.qos`) and the conversions between
messages and plain Python values (:mod:`lfo_msgs_py.codecs`). ``contract`` and ``codecs`` import no rclpy,
so pure cores (the bag reader, the experiment) can use them too.
"""

__version__ = "0.1.0"
