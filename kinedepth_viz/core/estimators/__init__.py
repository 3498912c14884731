"""Online estimators of the regressor parameters β (paper section "Online Estimation").

``make_estimator(name, **config)`` builds one by name; every keyword is a field of that estimator's
frozen config dataclass (defaults: the paper's values):

| name | class | config | β family |
| --- | --- | --- | --- |
| ``"kf"`` | ``KalmanEstimator`` | ``KalmanConfig`` | ``regressor=`` (poly2) |
| ``"lstm"`` | ``LstmEstimator`` | ``LstmConfig`` | ``regressor=`` (poly2) |
| ``"hybrid"`` | ``HybridEstimator`` | ``HybridConfig`` | ``regressor=`` (poly2) |
| ``"lsq"`` | ``LsqEstimator`` | ``LsqConfig`` | ``regressor=`` (poly2) |
| ``"affine"`` | ``AffineEstimator`` | ``AffineConfig`` | inverse_affine |
| ``"kf_disparity"`` | ``DisparityKalmanEstimator`` | ``DisparityKalmanConfig`` | inverse_affine |
"""
