"""Online-trained LSTM + MLP estimator of β (paper section "LSTM", eqs. lstm, mlp_pred, Algorithm 1).

How the keypoints form the input (our reading of eq. lstm and "append the last N values"):
each keypoint i is one element of the batch (batch = visible keypoints, as in "Implementation
details"). Its input at frame t is the vector of its last N relative depths
[r(γ^i_{t-N+1}), ..., r(γ^i_t)] (N features; a new keypoint's history is padded with its first
value). An ``LSTMCell`` advances each keypoint's own (h^i, c^i) by one step per frame; the states
are carried across frames (detached: truncated back-propagation of one frame).

Heads: the shared MLP gives per-keypoint coefficients β^i_t = β0 + MLP(h^i_t) (the auxiliary
"unique coefficients") and the frame's β_t = β0 + MLP(mean over valid i of h^i_t) (eq. mlp_pred).
A second MLP gives m^i_t = MLP_m([β^i_t, r^i_t]) (auxiliary metric depth). The last layer of the
β head starts at zero, so β starts exactly at β0 = [0, 1, 0] (the KF's initial mean).

Training per frame: τ Adam steps on Σ_i L_h(f(r^i, β_t), o^i) + α1 Σ_i L_h(f(r^i, β^i_t), o^i)
+ α2 Σ_i L_h(m^i_t, o^i) (Huber, threshold δ), each from the previous frame's (h, c). After the τ
steps one more forward pass with the trained weights gives the reported β_t and the new (h, c).
Invisible / invalid keypoints are masked: they are not in the batch and keep their h, c, history.

Covariance (the LSTM has none of its own): a Laplace-style approximation for this frame,
P_t = (Hᵀ H / s²_t + Σ0⁻¹)⁻¹, with H the design rows of the frame's valid keypoints and s²_t an
exponential moving average of the mean squared residual of β_t on them (started at Σo). It is
positive definite by construction (Σ0 ≻ 0). The spread of the β^i heads is not used: each β^i is
fitted to a single keypoint and is not identifiable, so its spread measures nothing about β.

Joint input (``LstmConfig.input = "joint"``, preset ``lstm_joint``): the other reading of eq. lstm's single
h_t. One ``LSTMCell`` (batch 1) reads the stacked histories of all M keypoints plus a visibility bit each,
M (N + 1) features, with the entries of keypoints not usable this frame set to zero (masked); β_t =
β0 + MLP(h_t). There is no per-keypoint h, so no β^i heads: the loss is Σ_i L_h(f(r^i, β_t), o^i) + α2 Σ_i
L_h(m^i_t, o^i) with m^i_t = MLP_m([β_t, r^i_t]). M is fixed at the first frame (a keypoint observation).

Determinism: weights are initialised from a ``torch.Generator`` seeded by ``seed``; CPU ops are
deterministic. ``num_threads`` (None: the caller's torch setting) is set only during ``step``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator

import numpy as np
import torch
from torch import nn

from ..regressors.registry import get_regressor
from ..types import BetaEstimate, Observation
from .base import CovarianceLike, as_covariance, check_observation_noise, usable_keypoints


@dataclasses.dataclass(frozen=True)
class LstmConfig:
    """Configuration of ``LstmEstimator`` (defaults: the paper's "Implementation details")."""

    history: int = 10
    """N, the number of past relative depths per keypoint fed to the LSTM."""
    hidden_size: int = 128
    """Size of the LSTM hidden state h."""
    mlp_hidden: int = 64
    """Width of the hidden layer of the β and depth MLPs (not given in the paper)."""
    lr: float = 1e-2
    """Adam learning rate."""
    tau: int = 20
    """τ, optimisation steps per frame."""
    huber_delta: float = 1.0
    """δ, the Huber loss threshold (m)."""
    alpha1: float = 1.0
    """α1, weight of the per-keypoint-β auxiliary loss."""
    alpha2: float = 1.0
    """α2, weight of the per-keypoint metric-depth auxiliary loss."""
    regressor: str = "poly2"
    """Regressor family (linear in β)."""
    beta0: tuple[float, ...] | None = None
    """Offset of the β head (β at start); None: the regressor's default ([0, 1, 0])."""
    sigma0: CovarianceLike = 1.0
    """Σ0, the prior that keeps the reported covariance positive definite."""
    sigma_o: CovarianceLike = 0.03
    """Σo (m²), scalar, (M,) or (M, M): its mean variance is the initial residual variance s² of the
    covariance estimate (the hybrid's Kalman update uses Σo itself)."""
    residual_ema: float = 0.1
    """Weight of the newest frame in the moving average of the residual variance."""
    min_residual_var: float = 1e-6
    """Floor of s² (m²), so an overfitted frame does not claim zero uncertainty."""
    seed: int = 0
    """Seed of the weight initialisation."""
    input: str = "keypoint"
    """How the keypoints enter the LSTM: ``"keypoint"`` (each keypoint one batch element with its own h^i, the
    default) or ``"joint"`` (one h over all keypoints' stacked, masked histories; module docstring)."""
    num_threads: int | None = 1
    """torch intra-op threads during ``step`` (the caller's setting is restored after); None: use
    the caller's. Default 1: batches of a few keypoints gain nothing from threads, and on a busy
    2-core machine thread synchronisation made a step 10-30x slower in our measurements."""

    def __post_init__(self) -> None:
        for name in ("history", "hidden_size", "mlp_hidden", "tau"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        check_observation_noise(self.sigma_o)
        for name in ("lr", "huber_delta", "min_residual_var"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        for name in ("alpha1", "alpha2"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if not 0.0 < self.residual_ema <= 1.0:
            raise ValueError(f"residual_ema must be in (0, 1], got {self.residual_ema!r}")
        if self.input not in ("keypoint", "joint"):
            raise ValueError(f"input must be 'keypoint' or 'joint', got {self.input!r}")
        if self.num_threads is not None and self.num_threads < 1:
            raise ValueError(f"num_threads must be >= 1 or None, got {self.num_threads!r}")


def mean_variance(sigma_o: CovarianceLike) -> float:
    """The mean variance of a scalar, (M,) or (M, M) Σo."""
    arr = np.asarray(sigma_o, dtype=np.float64)
    return float(np.mean(np.diagonal(arr) if arr.ndim == 2 else arr))


@contextlib.contextmanager
def torch_threads(num_threads: int | None) -> Iterator[None]:
    """Set torch's intra-op threads for a block and restore the caller's value after."""
    if num_threads is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(num_threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class _LstmNet(nn.Module):
    """An LSTMCell of ``input_size`` features, the β head and the metric-depth head, initialised from ``generator``."""

    def __init__(
        self, cfg: LstmConfig, input_size: int, num_params: int, beta0: np.ndarray, generator: torch.Generator
    ) -> None:
        super().__init__()
        self.cell = nn.LSTMCell(input_size, cfg.hidden_size)
        self.beta_head = nn.Sequential(
            nn.Linear(cfg.hidden_size, cfg.mlp_hidden), nn.Tanh(), nn.Linear(cfg.mlp_hidden, num_params)
        )
        self.depth_head = nn.Sequential(
            nn.Linear(num_params + 1, cfg.mlp_hidden), nn.Tanh(), nn.Linear(cfg.mlp_hidden, 1)
        )
        self.register_buffer("beta0", torch.as_tensor(beta0, dtype=torch.float32))
        with torch.no_grad():
            # PyTorch's default initialisation, but drawn from our generator (deterministic).
            bound = 1.0 / math.sqrt(cfg.hidden_size)
            for p in self.cell.parameters():
                p.uniform_(-bound, bound, generator=generator)
            for layer in (*self.beta_head, *self.depth_head):
                if isinstance(layer, nn.Linear):
                    b = 1.0 / math.sqrt(layer.in_features)
                    layer.weight.uniform_(-b, b, generator=generator)
                    layer.bias.uniform_(-b, b, generator=generator)
            self.beta_head[-1].weight.zero_()  # β starts at β0
            self.beta_head[-1].bias.zero_()


class _BetaNet(_LstmNet):
    """Per-keypoint histories as a batch: each keypoint its own h^i; β from the mean of the h^i."""

    def __init__(self, cfg: LstmConfig, num_params: int, beta0: np.ndarray, generator: torch.Generator) -> None:
        super().__init__(cfg, cfg.history, num_params, beta0, generator)

    def forward(
        self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        h1, c1 = self.cell(x, (h, c))
        pooled = h1.mean(dim=0, keepdim=True)
        both = self.beta_head(torch.cat([pooled, h1], dim=0)) + self.beta0  # one head pass for β and β^i
        beta, beta_i = both[0], both[1:]
        m = self.depth_head(torch.cat([beta_i, x[:, -1:]], dim=1)).squeeze(1)
        return h1, c1, beta, beta_i, m


class _JointBetaNet(_LstmNet):
    """One h over all keypoints' stacked, masked histories (N values and a visibility bit each)."""

    def __init__(
        self, cfg: LstmConfig, num_keypoints: int, num_params: int, beta0: np.ndarray, generator: torch.Generator
    ) -> None:
        super().__init__(cfg, num_keypoints * (cfg.history + 1), num_params, beta0, generator)

    def forward(
        self, x: torch.Tensor, r: torch.Tensor, h: torch.Tensor, c: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        h1, c1 = self.cell(x, (h, c))
        beta = self.beta_head(h1)[0] + self.beta0
        m = self.depth_head(torch.cat([beta.expand(r.shape[0], -1), r[:, None]], dim=1)).squeeze(1)
        return h1, c1, beta, m


class LstmEstimator:
    """The paper's online-trained LSTM estimator of β."""

    def __init__(self, config: LstmConfig | None = None) -> None:
        self.config = config if config is not None else LstmConfig()
        self.regressor = get_regressor(self.config.regressor)
        if not self.regressor.is_linear:
            raise ValueError(f"the LSTM estimator needs a regressor linear in beta; {self.regressor.name!r} is not")
        self.family = self.regressor.name
        p = self.regressor.num_params
        beta0 = self.regressor.default_beta if self.config.beta0 is None else np.asarray(self.config.beta0, float)
        if beta0.shape != (p,) or not np.all(np.isfinite(beta0)):
            raise ValueError(f"beta0 must be {p} finite numbers, got {self.config.beta0!r}")
        self._beta0 = beta0
        self._P0 = as_covariance(self.config.sigma0, p, "sigma0")
        self._P0_inv = np.linalg.inv(self._P0)
        self.reset()

    @property
    def initial_beta(self) -> np.ndarray:
        """(P,) β0, the offset of the β head (β before any training)."""
        return self._beta0.copy()

    def reset(self) -> None:
        """Fresh weights (seeded), zero states, empty histories (Algorithm 1, lines 4-5)."""
        cfg = self.config
        self.net: nn.Module | None = None  # the joint net needs M: built at the first frame
        if cfg.input == "keypoint":
            self._build_net(_BetaNet(cfg, self.regressor.num_params, self._beta0, self._generator()))
        self._num_keypoints: int | None = None
        self._h = self._c = self._hist = None
        self._seen = np.zeros(0, dtype=bool)
        self._resid_var = mean_variance(cfg.sigma_o)
        self._last = BetaEstimate(mean=self._beta0.copy(), cov=self._P0.copy(), family=self.family)

    def _generator(self) -> torch.Generator:
        return torch.Generator().manual_seed(int(self.config.seed))

    def _build_net(self, net: nn.Module) -> None:
        self.net = net
        try:  # one fused kernel per parameter: the optimiser step dominated the per-frame cost
            self.optimizer = torch.optim.Adam(net.parameters(), lr=self.config.lr, fused=True)
        except (RuntimeError, TypeError):
            self.optimizer = torch.optim.Adam(net.parameters(), lr=self.config.lr, foreach=True)

    def _init_keypoints(self, m: int) -> None:
        cfg = self.config
        hs = cfg.hidden_size
        if cfg.input == "joint":
            if self._num_keypoints is not None:
                raise ValueError(
                    f"the joint LSTM reads a fixed set of keypoints: got {m} after {self._num_keypoints} (reset it first)"
                )
            self._build_net(_JointBetaNet(cfg, m, self.regressor.num_params, self._beta0, self._generator()))
        self._num_keypoints = m
        rows = 1 if cfg.input == "joint" else m
        self._h = torch.zeros(rows, hs)
        self._c = torch.zeros(rows, hs)
        self._hist = np.zeros((m, self.config.history), dtype=np.float64)
        self._seen = np.zeros(m, dtype=bool)

    def _push_history(self, idx: np.ndarray, r: np.ndarray) -> None:
        fresh = ~self._seen[idx]
        self._hist[idx[fresh]] = r[fresh][:, None]  # pad a new keypoint's history with its first value
        new = idx[fresh]
        self._seen[new] = True
        self._hist[idx, :-1] = self._hist[idx, 1:]
        self._hist[idx, -1] = r

    def _covariance(self, H: np.ndarray, resid: np.ndarray) -> np.ndarray:
        cfg = self.config
        mse = float(np.mean(resid**2)) if resid.size else self._resid_var
        if np.isfinite(mse):
            self._resid_var = (1.0 - cfg.residual_ema) * self._resid_var + cfg.residual_ema * mse
        s2 = max(self._resid_var, cfg.min_residual_var)
        cov = np.linalg.inv(H.T @ H / s2 + self._P0_inv)
        return 0.5 * (cov + cov.T)

    def train_step(self, obs: Observation) -> tuple[BetaEstimate, np.ndarray, np.ndarray] | None:
        """τ online optimisation steps on this frame; returns (estimate, H, o) of the used keypoints.

        None when no keypoint is usable or the result is not finite (states and last estimate
        untouched).
        """
        if self._num_keypoints != obs.num_keypoints:
            self._init_keypoints(obs.num_keypoints)
        with np.errstate(over="ignore", invalid="ignore"):
            design = self.regressor.design(obs.rel)
        idx = usable_keypoints(obs, design)
        if idx.size == 0:
            return None
        cfg = self.config
        hist_before = self._hist.copy()
        seen_before = self._seen.copy()
        self._push_history(idx, obs.rel[idx])
        H_np, o_np = design[idx], obs.depth_m[idx]
        if cfg.input == "joint":
            beta_np = self._train_joint(idx, obs.rel[idx], H_np, o_np)
            if beta_np is None:
                self._hist, self._seen = hist_before, seen_before
                return None
            cov = self._covariance(H_np, H_np @ beta_np - o_np)
            self._last = BetaEstimate(mean=beta_np, cov=cov, family=self.family, nis=None, num_used=int(idx.size))
            return self._last, H_np, o_np
        x = torch.as_tensor(self._hist[idx], dtype=torch.float32)
        H = torch.as_tensor(H_np, dtype=torch.float32)
        o = torch.as_tensor(o_np, dtype=torch.float32)
        idx_t = torch.as_tensor(idx)
        h0, c0 = self._h[idx_t], self._c[idx_t]
        n = idx.size
        # The three Huber sums in one call: [f(r, β), f(r, β^i), m^i] against o, weighted [1, α1, α2].
        target = o.repeat(3)
        weight = torch.cat([torch.ones(n), torch.full((n,), float(cfg.alpha1)), torch.full((n,), float(cfg.alpha2))])
        huber = nn.functional.huber_loss
        with torch_threads(cfg.num_threads):
            for _ in range(cfg.tau):
                _, _, beta, beta_i, m = self.net(x, h0, c0)
                pred = torch.cat([H @ beta, (H * beta_i).sum(dim=1), m])
                loss = (weight * huber(pred, target, reduction="none", delta=cfg.huber_delta)).sum()
                if not torch.isfinite(loss):
                    break  # never step on a non-finite loss
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
            with torch.no_grad():
                h1, c1, beta, _, _ = self.net(x, h0, c0)
        beta_np = beta.double().numpy()
        if not (np.all(np.isfinite(beta_np)) and torch.isfinite(h1).all() and torch.isfinite(c1).all()):
            self._hist, self._seen = hist_before, seen_before
            return None
        self._h[idx_t], self._c[idx_t] = h1, c1
        cov = self._covariance(H_np, H_np @ beta_np - o_np)
        self._last = BetaEstimate(mean=beta_np, cov=cov, family=self.family, nis=None, num_used=int(idx.size))
        return self._last, H_np, o_np

    def _train_joint(self, idx: np.ndarray, r: np.ndarray, H_np: np.ndarray, o_np: np.ndarray) -> np.ndarray | None:
        """τ steps of the joint net on this frame (module docstring); β_t, or None if not finite (h, c kept)."""
        cfg = self.config
        feats = np.zeros((self._num_keypoints, cfg.history + 1))
        feats[idx, :-1] = self._hist[idx]
        feats[idx, -1] = 1.0  # the visibility bit; masked keypoints are all zeros
        x = torch.as_tensor(feats.reshape(1, -1), dtype=torch.float32)
        r_t = torch.as_tensor(r, dtype=torch.float32)
        H = torch.as_tensor(H_np, dtype=torch.float32)
        o = torch.as_tensor(o_np, dtype=torch.float32)
        huber = nn.functional.huber_loss
        with torch_threads(cfg.num_threads):
            for _ in range(cfg.tau):
                _, _, beta, m = self.net(x, r_t, self._h, self._c)
                loss = huber(H @ beta, o, reduction="sum", delta=cfg.huber_delta) + cfg.alpha2 * huber(
                    m, o, reduction="sum", delta=cfg.huber_delta
                )
                if not torch.isfinite(loss):
                    break
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
            with torch.no_grad():
                h1, c1, beta, _ = self.net(x, r_t, self._h, self._c)
        beta_np = beta.double().numpy()
        if not (np.all(np.isfinite(beta_np)) and torch.isfinite(h1).all() and torch.isfinite(c1).all()):
            return None
        self._h, self._c = h1, c1
        return beta_np

    def step(self, obs: Observation) -> BetaEstimate:
        """Train τ steps on the frame, return β_t = MLP(h_t); with nothing usable, hold the last β."""
        out = self.train_step(obs)
        if out is None:
            return dataclasses.replace(self._last, nis=None, num_used=0)
        return out[0]
