"""The robot: URDF model, batched forward kinematics and link geometry.

Upstream of the keypoint source (docs/architecture.md): joint angles q -> link poses
``T_base_link`` (the product of joint transforms in paper eq. observation) -> keypoint positions
``T_base_link p^i`` in the base frame. The default robot is the Franka Panda shipped by the PyPI
package ``example-robot-data``; any URDF works.

FK runs in pytorch-kinematics (float64). pytorch-kinematics ignores ``<mimic>``, so the actuated
joint vector (yourdfpy's order, e.g. 8 values for the Panda) is expanded here to the chain's joint
vector (9 for the Panda) with each mimic joint's multiplier and offset.
"""

from __future__ import annotations

import contextlib
import functools
import io
import threading
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
import trimesh
import yourdfpy

from ..core.errors import one_line
from .keypoint_spec import KeypointSpec, parse_keypoint_spec
from .urdf import PANDA, load_urdf

_FK_CACHE_SIZE = 8
"""Single configurations whose FK is kept (``RobotModel.fk``)."""

PANDA_HOME_Q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.04])
"""A neutral Panda configuration (7 arm joints in rad + finger opening in m), inside the limits."""


class RobotModel:
    """A URDF robot: joint limits, batched FK (pytorch-kinematics) and per-link meshes.

    Build with :meth:`RobotModel.load`.
    """

    def __init__(self, urdf: yourdfpy.URDF, urdf_path: Path, mesh_kind: Literal["collision", "visual"]) -> None:
        import pytorch_kinematics as pk
        import torch

        self._torch = torch
        self._urdf = urdf
        self._urdf_path = urdf_path
        self._mesh_kind = mesh_kind
        self._link_meshes: dict[str, dict[str, trimesh.Trimesh]] = {}
        self._actuated = tuple(urdf.actuated_joint_names)
        self._links = tuple(link.name for link in urdf.robot.links)
        lim = []
        for name in self._actuated:
            j = urdf.joint_map[name]
            lo, hi = (
                (-np.pi, np.pi) if j.type == "continuous" else (-1.0, 1.0) if j.type == "prismatic" else (-np.pi, np.pi)
            )
            if (
                j.limit is not None
                and j.type != "continuous"
                and j.limit.lower is not None
                and j.limit.upper is not None
            ):
                lo, hi = float(j.limit.lower), float(j.limit.upper)
            lim.append((lo, hi))
        self._limits = np.array(lim, dtype=np.float64).reshape(-1, 2)
        # pytorch-kinematics prints "Unknown attribute" lines for tags it skips; keep the console clean.
        self._chain = None  # a robot without joints is a single rigid body: FK is the identity
        self._fk_cache: dict[bytes, dict[str, np.ndarray]] = {}  # the last few single configurations
        self._fk_lock = threading.Lock()
        try:
            if urdf.robot.joints:
                with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                    self._chain = pk.build_chain_from_urdf(urdf_path.read_bytes()).to(dtype=torch.float64)
        except Exception as e:  # one clear line instead of a parser traceback
            raise ValueError(
                f"{urdf_path}: pytorch-kinematics cannot build a chain ({type(e).__name__}: {e})"
            ) from None
        # chain joint i <- actuated column src[i] * mult[i] + off[i] (mimic joints; see module doc)
        chain_joints = [] if self._chain is None else self._chain.get_joint_parameter_names()
        src, mult, off = [], [], []
        for name in chain_joints:
            j = urdf.joint_map[name]
            if j.mimic is not None:
                if j.mimic.joint not in self._actuated:
                    raise ValueError(f"{urdf_path}: joint {name!r} mimics {j.mimic.joint!r}, which is not actuated")
                src.append(self._actuated.index(j.mimic.joint))
                mult.append(1.0 if j.mimic.multiplier is None else float(j.mimic.multiplier))
                off.append(0.0 if j.mimic.offset is None else float(j.mimic.offset))
            else:
                src.append(self._actuated.index(name))
                mult.append(1.0)
                off.append(0.0)
        self._src = np.array(src, dtype=np.int64)
        self._mult = np.array(mult)
        self._off = np.array(off)

    # ----------------------------------------------------------------- construction
    @staticmethod
    def load(
        urdf_path: str | Path | None = None, *, mesh_kind: Literal["collision", "visual"] = "collision"
    ) -> RobotModel:
        """Load a URDF (None: the Franka Panda from ``example-robot-data``).

        Args:
            urdf_path: the URDF file, or None for the Panda.
            mesh_kind: which geometry :meth:`link_meshes` returns (and rendering uses).

        Raises:
            FileNotFoundError: the URDF or one of its meshes does not exist.
            ValueError: the file is not a valid URDF.
        """
        if mesh_kind not in ("collision", "visual"):
            raise ValueError(f"mesh_kind must be 'collision' or 'visual', got {mesh_kind!r}")
        urdf, path = load_urdf(urdf_path)
        return RobotModel(urdf, path, mesh_kind)

    @staticmethod
    def from_name(robot: str, *, mesh_kind: Literal["collision", "visual"] = "collision") -> RobotModel:
        """Load a robot by the name recordings and the CLI use: ``PANDA`` (or "") or a URDF path."""
        return RobotModel.load(None if robot in ("", PANDA) else robot, mesh_kind=mesh_kind)

    # ----------------------------------------------------------------- properties
    @property
    def urdf(self) -> yourdfpy.URDF:
        """The yourdfpy model (visual and collision scene graphs with meshes loaded), e.g. for viser."""
        return self._urdf

    @property
    def urdf_path(self) -> Path:
        """Absolute path of the URDF file."""
        return self._urdf_path

    @property
    def mesh_kind(self) -> str:
        """'collision' or 'visual': the geometry of :meth:`link_meshes`."""
        return self._mesh_kind

    @property
    def actuated_joint_names(self) -> tuple[str, ...]:
        """Names of the J actuated joints, in the order of q (yourdfpy's order; mimic joints excluded)."""
        return self._actuated

    @property
    def num_joints(self) -> int:
        """J, the length of q."""
        return len(self._actuated)

    @property
    def joint_limits(self) -> np.ndarray:
        """(J, 2) float64 [lower, upper] per actuated joint (continuous / unlimited: ±π rad, ±1 m)."""
        return self._limits.copy()

    @property
    def link_names(self) -> tuple[str, ...]:
        """All link names (including frames on fixed joints), in URDF order."""
        return self._links

    @property
    def home_q(self) -> np.ndarray:
        """(J,) a neutral configuration: the Panda's ``PANDA_HOME_Q``, else zeros clipped to the limits."""
        if self._actuated == tuple([f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1"]):
            return PANDA_HOME_Q.copy()
        return self.clip_to_limits(np.zeros(self.num_joints))

    # ----------------------------------------------------------------- joint space
    def check_q(self, q: npt.ArrayLike) -> np.ndarray:
        """Validate q: shape (J,) or (B, J), finite. Returns it as float64. Raises ValueError."""
        arr = np.asarray(q, dtype=np.float64)
        if arr.ndim not in (1, 2) or arr.shape[-1] != self.num_joints:
            raise ValueError(f"q must have shape ({self.num_joints},) or (B, {self.num_joints}), got {arr.shape}")
        bad = ~np.isfinite(arr)
        if bad.any():
            idx = np.argwhere(bad)[0]
            kind = "NaN" if np.isnan(arr[tuple(idx)]) else "inf"
            where = f" (batch row {idx[0]})" if arr.ndim == 2 else ""
            raise ValueError(f"q contains {kind} at joint {self._actuated[idx[-1]]}{where}")
        return arr

    def clip_to_limits(self, q: npt.ArrayLike) -> np.ndarray:
        """q (J,) or (B, J) clipped into the joint limits."""
        arr = self.check_q(q)
        return np.clip(arr, self._limits[:, 0], self._limits[:, 1])

    def random_configuration(
        self, rng: np.random.Generator, n: int | None = None, *, margin: float = 0.05
    ) -> np.ndarray:
        """Uniform random q within the limits, ``margin`` (a fraction of each joint's range) away from them.

        Returns:
            (J,) if ``n`` is None else (n, J) float64.
        """
        if not 0.0 <= margin < 0.5:
            raise ValueError(f"margin is a fraction of the joint range in [0, 0.5), got {margin}")
        lo, hi = self._limits[:, 0], self._limits[:, 1]
        pad = margin * (hi - lo)
        shape = (self.num_joints,) if n is None else (int(n), self.num_joints)
        return rng.uniform(lo + pad, hi - pad, size=shape)

    # ----------------------------------------------------------------- kinematics
    def fk(self, q: npt.ArrayLike) -> dict[str, np.ndarray]:
        """Forward kinematics of every link (fixed frames included).

        Args:
            q: (J,) or (B, J) actuated joint values.

        Returns:
            link name -> (4, 4) float64 ``T_base_link`` for 1-D q, else (B, 4, 4).
        """
        arr = self.check_q(q)
        if arr.ndim == 1:
            # one configuration is often asked several times per control step (renderer, keypoints,
            # state, contact test): the last few are kept, and a call gets copies of the same numbers
            key = arr.tobytes()
            with self._fk_lock:
                kept = self._fk_cache.get(key)
            if kept is None:
                kept = {k: v[0] for k, v in self._fk_batch(arr[None]).items()}
                with self._fk_lock:
                    while len(self._fk_cache) >= _FK_CACHE_SIZE:
                        self._fk_cache.pop(next(iter(self._fk_cache)))
                    self._fk_cache[key] = kept
            return {k: v.copy() for k, v in kept.items()}
        return self._fk_batch(arr)

    def _fk_batch(self, batch: np.ndarray) -> dict[str, np.ndarray]:
        """FK of (B, J) checked joint values: link name -> (B, 4, 4) float64."""
        if self._chain is None:
            res = {name: np.tile(np.eye(4), (len(batch), 1, 1)) for name in self._links}
        else:
            th = batch[:, self._src] * self._mult + self._off
            out = self._chain.forward_kinematics(self._torch.from_numpy(np.ascontiguousarray(th)))
            res = {name: tf.get_matrix().detach().numpy().astype(np.float64, copy=False) for name, tf in out.items()}
        return res

    def keypoint_positions(self, q: npt.ArrayLike, spec: tuple[KeypointSpec, ...]) -> np.ndarray:
        """Keypoints in the base frame: ``T_base_link(q) p^i`` (paper eq. observation, before T_c^b).

        Returns:
            (M, 3) float64 for 1-D q, else (B, M, 3).
        """
        for s in spec:
            if s.link not in self._links:
                raise ValueError(f"keypoint {s.name!r}: unknown link {s.link!r}")
        T = self.fk(q)
        pts = [T[s.link][..., :3, :3] @ s.offset_m + T[s.link][..., :3, 3] for s in spec]
        return np.stack(pts, axis=-2)

    # ----------------------------------------------------------------- geometry
    def geometry_pieces(self, kind: Literal["collision", "visual"] | None = None):
        """Yield ``(link, T_link_geom (4, 4), geometry)`` for every non-empty mesh piece of the URDF.

        One walk over yourdfpy's scene graph, shared by ``link_meshes`` and by whoever needs the
        pieces' own attributes (e.g. COLLADA material colours, which merging loses).
        """
        kind = self._mesh_kind if kind is None else kind
        scene = self._urdf.collision_scene if kind == "collision" else self._urdf.scene
        parents = scene.graph.transforms.parents
        for node in scene.graph.nodes_geometry:
            link = parents[node]
            T_link_geom, geom_name = scene.graph.get(frame_to=node, frame_from=link)
            geom = scene.geometry[geom_name]
            if isinstance(geom, trimesh.Trimesh) and len(geom.faces) > 0:
                yield link, T_link_geom, geom

    def link_meshes(self, kind: Literal["collision", "visual"] | None = None) -> dict[str, trimesh.Trimesh]:
        """Each link's geometry (``kind``, default ``mesh_kind``) merged into one mesh in the link frame (cached).

        Links without geometry are absent. Origins and mesh scales of the URDF are applied; the
        pieces are concatenated in ``geometry_pieces`` order.
        """
        kind = self._mesh_kind if kind is None else kind
        if kind not in self._link_meshes:
            pieces: dict[str, list[trimesh.Trimesh]] = {}
            for link, T_link_geom, geom in self.geometry_pieces(kind):
                # primitives (Box, Cylinder...) refuse the slightly non-rigid float32-parsed transforms
                m = geom.to_mesh() if isinstance(geom, trimesh.primitives.Primitive) else geom.copy()
                m.apply_transform(T_link_geom)
                pieces.setdefault(link, []).append(m)
            self._link_meshes[kind] = {
                link: (ms[0] if len(ms) == 1 else trimesh.util.concatenate(ms)) for link, ms in pieces.items()
            }
        return self._link_meshes[kind]

    def rigid_neighbours(self, link: str) -> frozenset[str]:
        """Links rigidly attached to ``link`` (via fixed joints) plus those one movable joint away
        from that rigid group: the links whose surface may show at a keypoint of ``link``."""

        def group(start: str) -> set[str]:
            seen, todo = {start}, [start]
            while todo:
                cur = todo.pop()
                for j in self._urdf.robot.joints:
                    if j.type == "fixed" and cur in (j.parent, j.child):
                        other = j.child if cur == j.parent else j.parent
                        if other not in seen:
                            seen.add(other)
                            todo.append(other)
            return seen

        own = group(link)
        out = set(own)
        for j in self._urdf.robot.joints:
            if j.type != "fixed" and (j.parent in own) != (j.child in own):
                out |= group(j.child if j.parent in own else j.parent)
        return frozenset(out)


@functools.cache
def default_robot(mesh_kind: Literal["collision", "visual"] = "visual") -> RobotModel:
    """The Franka Panda, loaded once per process and mesh kind (benchmark and pick-place workers)."""
    return RobotModel.load(None, mesh_kind=mesh_kind)


def robot_with_keypoints(
    robot: str,
    keypoints_toml: str,
    *,
    mesh_kind: Literal["collision", "visual"] = "visual",
    recording: str = "recording",
) -> tuple[RobotModel, tuple[KeypointSpec, ...]]:
    """The robot and keypoint spec a recording names: ``robot`` as for ``RobotModel.from_name`` and the
    spec's TOML text (recordings carry it in their meta), checked against the robot's links.

    Raises:
        ValueError: one line naming ``recording`` and the ``meta.json`` field (``robot`` or ``keypoints_toml``).
    """
    try:
        model = RobotModel.from_name(robot, mesh_kind=mesh_kind)
    except Exception as e:  # a missing URDF, a broken mesh: the user's field is meta.json robot
        raise ValueError(f"{recording}: meta.json robot: {one_line(e)}") from None
    source = f"{recording}: meta.json keypoints_toml"
    return model, parse_keypoint_spec(keypoints_toml, source=source, link_names=tuple(model.link_names))
