"""KineDepth-Viz: online metric depth from one RGB camera, with a robot arm as the measuring stick.

The public surface is this file. The estimation core (camera, regressors, estimators, pipeline)
imports neither viser nor the simulator::

    import kinedepth_viz as kd
    est = kd.make_estimator("kf", sigma0=1.0, sigma_t=0.5, sigma_o=0.03)
    b = est.step(kd.Observation(rel=r_at_keypoints, depth_m=o_at_keypoints))  # b.mean (3,), b.cov (3, 3)
    depth_m = kd.get_regressor("poly2").apply(rel_map, b.mean)

Heavier pieces live in their modules: ``kinedepth_viz.robot`` (URDF + FK), ``.keypoints``,
``.recording``, ``.mde`` (ONNX Depth Anything V2), ``.sim``, ``.control``, ``.evaluation``, ``.app``.
"""

from __future__ import annotations

from .camera import PinholeCamera as PinholeCamera
from .estimators import ESTIMATORS as ESTIMATORS
from .estimators import AffineConfig as AffineConfig
from .estimators import AffineEstimator as AffineEstimator
from .estimators import DisparityKalmanConfig as DisparityKalmanConfig
from .estimators import DisparityKalmanEstimator as DisparityKalmanEstimator
from .estimators import Estimator as Estimator
from .estimators import HybridConfig as HybridConfig
from .estimators import HybridEstimator as HybridEstimator
from .estimators import KalmanConfig as KalmanConfig
from .estimators import KalmanEstimator as KalmanEstimator
from .estimators import LsqConfig as LsqConfig
from .estimators import LsqEstimator as LsqEstimator
from .estimators import LstmConfig as LstmConfig
from .estimators import LstmEstimator as LstmEstimator
from .estimators import make_estimator as make_estimator
from .estimators import oracle_estimate as oracle_estimate
from .pipeline import DepthPipeline as DepthPipeline
from .pipeline import PipelineResult as PipelineResult
from .pipeline import metric_depth as metric_depth
from .regressors import REGRESSORS as REGRESSORS
from .regressors import Regressor as Regressor
from .regressors import RelStats as RelStats
from .regressors import RelTransform as RelTransform
from .regressors import get_regressor as get_regressor
from .regressors import transform_rel as transform_rel
from .types import BetaEstimate as BetaEstimate
from .types import Frame as Frame
from .types import Observation as Observation

__version__ = "0.1.0"
