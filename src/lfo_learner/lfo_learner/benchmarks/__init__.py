"""Every benchmark of lfo, run as ``lfo bench NAME``: each prints its figures and the ratio against a baseline
measured in the same run (the machines are shared and noisy)."""
