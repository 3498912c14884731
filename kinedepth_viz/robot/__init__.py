"""The robot as a measuring stick: URDF + forward kinematics, keypoint specs, ray casting against its meshes, kinematics helpers.

See docs/architecture.md for the data flow and the import rules.
"""
