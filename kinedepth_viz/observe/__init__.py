"""Observation sources: from joint angles, the camera and a relative depth map to the (r, o) samples that update beta.

See docs/architecture.md for the data flow and the import rules.
"""
