"""The closed-loop marker pick-and-place task in simulation (paper Table II) and its controller.

See docs/architecture.md for the data flow and the import rules.
"""
