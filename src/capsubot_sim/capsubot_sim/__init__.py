"""Exact event-driven model of the capsule robot (paper eqs. 1-5) and a simulator node standing in
for supply and robot."""
