"""Known parameters of every regressor family, shared by the regressor and pipeline tests."""

KNOWN_BETAS: dict[str, list[float]] = {
    "poly2": [0.1, -0.5, 2.0],
    "linear": [-0.3, 1.5],
    "power": [1.2, -0.8],
    "rational": [0.2, 1.0, 0.5],
    "log": [-0.4, 1.3],
    "gaussian": [1.5, 0.8, 1.2],
    "inverse_affine": [0.6, 0.2],
}
