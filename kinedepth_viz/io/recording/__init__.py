"""The on-disk recording format: reader, writer, meta.json and frame codecs.

See docs/architecture.md for the data flow and the import rules.
"""
