"""Sensor models: a measured feature -> a mixture over the object pose (numpy only)."""
