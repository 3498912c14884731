"""KineDepth-Viz: online metric depth from one RGB camera, with a robot arm as the measuring stick.

The public surface is this file. The estimation core (camera, regressors, estimators, pipeline)
imports neither viser nor the simulator::

    import kinedepth_viz as kd
    est = kd.make_estimator("kf", sigma0=1.0, sigma_t=0.5, sigma_o=0.03)
    b = est.step(kd.Observation(rel=r_at_keypoints, depth_m=o_at_keypoints))  # b.mean (3,), b.cov (3, 3)
    depth_m = kd.get_regressor("poly2").apply(rel_map, b.mean)

Static-scene anchoring (docs/anchoring.md)::

    anchor, est = kd.StaticAnchor(), kd.AnchoredEstimator(kd.make_estimator("kf_disparity", sigma_t=1e-5))
    fit = anchor.update(rel_map, robot_mask)          # r_t = s_t r_ref + d_t on the static pixels
    b = est.step(kd.Observation(rel=r_at_keypoints, depth_m=o_at_keypoints, anchor=fit))  # β in rel_map's own r

Heavier pieces live in their rooms (docs/architecture.md): ``kinedepth_viz.robot`` (URDF + FK),
``.observe`` (keypoints, ``robot_mask``), ``.io`` (recordings, ONNX Depth Anything V2), ``.sim``,
``.eval``, ``.pickplace``, ``.app``.
"""

from __future__ import annotations

from .core.anchoring import AnchorConfig as AnchorConfig
from .core.anchoring import AnchorFit as AnchorFit
from .core.anchoring import StaticAnchor as StaticAnchor
from .core.camera import PinholeCamera as PinholeCamera
from .core.estimators.anchored import AnchoredEstimator as AnchoredEstimator
from .core.estimators.base import Estimator as Estimator
from .core.estimators.baselines import AffineConfig as AffineConfig
from .core.estimators.baselines import AffineEstimator as AffineEstimator
from .core.estimators.baselines import LsqConfig as LsqConfig
from .core.estimators.baselines import LsqEstimator as LsqEstimator
from .core.estimators.baselines import oracle_estimate as oracle_estimate
from .core.estimators.hybrid import HybridConfig as HybridConfig
from .core.estimators.hybrid import HybridEstimator as HybridEstimator
from .core.estimators.kalman import DisparityKalmanConfig as DisparityKalmanConfig
from .core.estimators.kalman import DisparityKalmanEstimator as DisparityKalmanEstimator
from .core.estimators.kalman import KalmanConfig as KalmanConfig
from .core.estimators.kalman import KalmanEstimator as KalmanEstimator
from .core.estimators.lstm import LstmConfig as LstmConfig
from .core.estimators.lstm import LstmEstimator as LstmEstimator
from .core.estimators.registry import ESTIMATORS as ESTIMATORS
from .core.estimators.registry import make_estimator as make_estimator
from .core.pipeline import DepthPipeline as DepthPipeline
from .core.pipeline import PipelineResult as PipelineResult
from .core.pipeline import metric_depth as metric_depth
from .core.regressors.base import Regressor as Regressor
from .core.regressors.base import RelStats as RelStats
from .core.regressors.base import RelTransform as RelTransform
from .core.regressors.base import transform_rel as transform_rel
from .core.regressors.registry import REGRESSORS as REGRESSORS
from .core.regressors.registry import get_regressor as get_regressor
from .core.types import BetaEstimate as BetaEstimate
from .core.types import Frame as Frame
from .core.types import Observation as Observation

__version__ = "0.1.0"
