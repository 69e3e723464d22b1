"""lfo_learner."""
