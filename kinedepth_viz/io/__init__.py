"""Data in and out: recordings, calibration files, ROS bags, live sources, relative-depth models.

See docs/architecture.md for the data flow and the import rules.
"""
