"""LeRobot v3 datasets (parquet + mp4) in and out: the import to a recording and a small writer.

See docs/architecture.md for the data flow and the import rules, docs/live.md for the command.
"""
