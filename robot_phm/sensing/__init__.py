"""Stereo measurement of the target: camera and rig models, target geometry, detection."""
