"""The rclpy nodes of lfo_sim: ``simulator`` (the world) and ``expert`` (the demonstrator that drives it)."""
