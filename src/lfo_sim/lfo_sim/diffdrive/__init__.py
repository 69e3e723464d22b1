"""A second simulated world: a differential-drive robot (TurtleBot3-like) in rooms, with a 360-beam lidar.

Pure core (no rclpy): rooms and their text format (:mod:`.rooms`), unicycle kinematics and disc collisions
(:mod:`.kinematics`, :mod:`.geometry`), vectorised ray casting (:mod:`.lidar`), the world state
(:mod:`.world`), memory-driven demonstrators and their registry (:mod:`.demonstrators`, :mod:`.registry`) and the
reference loop :func:`~lfo_sim.diffdrive.episode.run_diffdrive_episode` that a DDS run must reproduce.
"""
