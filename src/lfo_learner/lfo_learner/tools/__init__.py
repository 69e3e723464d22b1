"""Tools around the cores, with no rclpy at import: process supervision (``processes``), the process line-ups
of ``lfo demo`` and ``lfo dataset record`` (``sessions``), plots, progress bars, and the monitor's pure view
(``monitor_view``)."""
