"""The kinedepth-viz command line: one module per subcommand and the shared flags.

See docs/architecture.md for the data flow and the import rules.
"""
