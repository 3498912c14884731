"""Regressor families Z = f(r, β) mapping relative depth to metric depth (paper eq. depth_regressor).

See docs/architecture.md.
"""
