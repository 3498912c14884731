"""The estimation core: frames and observations, the camera, regressor families, beta estimators, the metric-depth pipeline. Imports nothing else of the package.

See docs/architecture.md for the data flow and the import rules.
"""
