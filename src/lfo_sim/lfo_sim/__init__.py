"""lfo_sim."""
