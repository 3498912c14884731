"""Σ tuning without ground truth: the self-supervised objectives, the Optuna study, the method file.

``data`` (a recording observed once), ``objective`` (held-out keypoint error, NIS calibration, GT
scene error of one setting), ``study`` (the seeded, resumable Optuna study), ``method_file`` (the
TOML that ``tune --best-config`` writes and ``--config`` loads). docs/tuning.md.
"""
