"""The browser app (viser): replay a recording, watch metric depth, tune the estimator live.

The only package that imports viser. ``ReplaySession`` (``session.py``) is the viser-free core;
``App``/``serve`` (``server.py``) the loop; ``export_static`` (``export.py``) the offline ``.viser`` file.
Importing this package does not import viser. See docs/architecture.md.
"""
