"""Calibration of the capsule robot: sweep experiments, identification of the model from measured
velocities, and the velocity maps made from a model or from measurements (paper sect. 7)."""
