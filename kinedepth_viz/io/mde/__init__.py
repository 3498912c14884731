"""Relative depth models (Depth Anything V2 through ONNX or transformers), their export and their on-disk cache.

See docs/architecture.md for the data flow and the import rules.
"""
