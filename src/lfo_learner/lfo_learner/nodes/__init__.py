"""Every rclpy node of lfo_learner, one Node class per module (the only modules here that import rclpy).

``recorder`` (topics → MCAP), ``player`` (MCAP → topics), ``learner`` (predict or control online),
``monitor`` (the live view's subscriber), ``relay`` (the null node of the latency benchmark). Each is a thin
shell: parameters, subscriptions and publishers around a pure core from ``bag``, ``data``, ``models`` or
``learning``.
"""
