"""Adaptive flights: the live map replans the plan being flown (controllers and the replan worker)."""
