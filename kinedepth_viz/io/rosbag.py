"""ROS bag -> recording: turn a real robot's camera and joint-state log into a replayable recording.

Reads ROS1 ``.bag`` files and ROS2 bags (a folder with ``metadata.yaml`` and ``.db3``/``.mcap``
files, or one of those files) with ``rosbags``' ``AnyReader``; no ROS installation is needed. The
result is an RGB-only recording (``has_rel``, ``has_gt``, ``has_seg`` all False): relative depth is
computed later (``io.mde.cache.recording_relative_depth``), there is no ground truth.

Messages used:

- images: ``sensor_msgs/Image`` (encodings rgb8, bgr8, mono8, rgba8, bgra8) or
  ``sensor_msgs/CompressedImage`` (whatever ``cv2.imdecode`` reads: jpeg, png, ...);
- joints: ``sensor_msgs/JointState`` (``name`` + ``position``; messages may carry any subset of
  the joints, e.g. arm and gripper published separately on one topic);
- intrinsics: ``sensor_msgs/CameraInfo`` (the first message; ``K``/``k``, ``width``, ``height``,
  ``D``/``d`` and ``distortion_model``).

Time: a message's time is its ``header.stamp``, or the bag's receive time where the stamp is zero.
Each image gets the joint angles linearly interpolated at its time, per joint, from that joint's
own samples. Images before the last joint's first sample or after the first joint's last sample
(no interpolation possible) are dropped and counted. Frame ``t`` is relative to the first kept image.
The recording's nominal fps is 1 / median spacing of the kept image stamps.

Distortion: a CameraInfo with non-zero ``D`` is *undistorted* by default (``cv2`` remap onto the
same ``K`` and size, ``plumb_bob``/``rational_polynomial``/``equidistant``), because everything
downstream assumes an ideal pinhole (``PinholeCamera``); corners of a strongly barrel-distorted
image come out black. ``distortion="ignore"`` keeps the raw pixels and adds a note instead.

The extrinsics file (``--extrinsics``): see ``calibration``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..core.camera import PinholeCamera
from ..core.types import Frame
from ..robot.urdf import PANDA
from .calibration import CalibrationError, Extrinsics, load_extrinsics
from .recording.meta import FALLBACK_FPS, RecordingMeta
from .recording.writer import RecordingWriter, check_recording_target
from .ros_messages import RosbagImportError, decode_image, interpolate_joints, short_type, stamp_ns, undistorter


@dataclasses.dataclass(frozen=True)
class ImportReport:
    """What ``import_rosbag`` did."""

    path: Path
    """The recording folder written."""
    num_frames: int
    """Frames written."""
    images_in_bag: int
    """Messages on the image topic."""
    dropped_outside: int
    """Images dropped because they lie outside the joint-state time span."""
    fps: float
    """Nominal frame rate written to ``meta.json`` (from the kept image stamps), Hz."""
    camera: PinholeCamera
    """The recording's camera."""
    notes: tuple[str, ...]
    """Human-readable remarks (distortion handling, which K was used, ...)."""


# ----------------------------------------------------------------------------- import
def _open_reader(bag: Path):  # -> an open AnyReader
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    if not bag.exists():
        raise RosbagImportError(f"{bag}: no such bag file or folder")
    if bag.is_file() and bag.suffix in (".db3", ".mcap"):
        bag = bag.parent  # a ROS2 bag is its folder (metadata.yaml lists the storage files)
    is1 = bag.suffix == ".bag"
    # Definitions embedded in the bag win; the default store serves bags written without them.
    store = get_typestore(Stores.ROS1_NOETIC if is1 else Stores.ROS2_HUMBLE)
    try:
        reader = AnyReader([bag], default_typestore=store)
        reader.open()
    except Exception as e:  # rosbags raises its own error types for unreadable bags
        raise RosbagImportError(f"{bag}: cannot open bag ({type(e).__name__}: {e})") from None
    return reader


def _connections(reader: Any, topic: str, allowed: tuple[str, ...], what: str) -> list[Any]:
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        avail = ", ".join(
            f"{c.topic} ({short_type(c.msgtype)})" for c in sorted(reader.connections, key=lambda c: c.topic)
        )
        raise RosbagImportError(f"{what} topic {topic!r} is not in the bag; topics: {avail or 'none'}")
    bad = sorted({short_type(c.msgtype) for c in conns} - set(allowed))
    if bad:
        raise RosbagImportError(f"{what} topic {topic!r} has type {bad[0]}, expected {' or '.join(allowed)}")
    return conns


def _keypoints_text(keypoints: str | Path | None, model: Any) -> str:  # model: RobotModel | None
    """The keypoint spec the recording embeds: only a file that parses (and fits the robot's links when
    the robot was loaded), so no other file's text is ever copied into a recording."""
    from ..robot.keypoint_spec import DEFAULT_KEYPOINT_SPEC, read_keypoint_spec

    try:
        links = None if model is None else model.link_names
        return read_keypoint_spec(keypoints or DEFAULT_KEYPOINT_SPEC, link_names=links)[0]
    except (OSError, ValueError) as e:
        raise RosbagImportError(f"keypoints: {e}") from None


def _joint_series(
    raw: Mapping[str, list[tuple[int, float]]],
    names: Sequence[str],
    joint_map: Mapping[str, str],
    joint_defaults: Mapping[str, float],
    topic: str,
    t_ref: int,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per recording joint: (times in s from ``t_ref``, positions), sorted; a default is constant forever."""
    samples = {}
    for n in names:
        bag_name = joint_map.get(n, n)
        if bag_name in raw:
            s = sorted(raw[bag_name])
            samples[n] = (np.array([(a - t_ref) / 1e9 for a, _ in s]), np.array([b for _, b in s]))
        elif n in joint_defaults:
            samples[n] = (np.array([-np.inf, np.inf]), np.full(2, joint_defaults[n]))
        else:
            alias = f" (looked for {bag_name!r})" if bag_name != n else ""
            raise RosbagImportError(
                f"joint {n!r}{alias} is not in the {topic!r} messages, which name "
                f"{sorted(raw)}; map it (--joint-map) or fix it (--joint-default)"
            )
    return samples


def import_rosbag(
    bag: str | Path,
    out: str | Path,
    *,
    image_topic: str,
    joint_topic: str,
    camera_info_topic: str | None = None,
    extrinsics: str | Path | Extrinsics | None = None,
    robot: str = PANDA,
    joint_names: Sequence[str] | None = None,
    joint_map: Mapping[str, str] | None = None,
    joint_defaults: Mapping[str, float] | None = None,
    keypoints: str | Path | None = None,
    stride: int = 1,
    max_frames: int | None = None,
    distortion: Literal["undistort", "ignore"] = "undistort",
    rgb_format: Literal["png", "jpeg"] = "png",
    force: bool = False,
    progress: bool = True,
    source: str = "",
) -> ImportReport:
    """Convert a ROS bag into an RGB-only recording at ``out`` (details in the module docstring).

    Args:
        bag: ROS1 ``.bag`` file, or ROS2 bag folder (or its ``.db3``/``.mcap`` file).
        out: recording folder to create.
        image_topic: ``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage`` topic.
        joint_topic: ``sensor_msgs/JointState`` topic.
        camera_info_topic: ``sensor_msgs/CameraInfo`` topic (None: K, width, height from ``extrinsics``).
        extrinsics: the extrinsics file (or its parsed content); required (T_cam_base).
        robot: "panda" or a URDF path, stored in the recording; gives the joint order unless ``joint_names``.
        joint_names: the recording's joint order (the robot's actuated joints), skipping the URDF load.
        joint_map: recording joint name -> name in the bag's JointState messages, where they differ.
        joint_defaults: constant values for joints that are not in the bag (e.g. a gripper finger).
        keypoints: keypoint spec TOML stored in the recording (default: the Panda spec; required
            with a URDF robot).
        stride: keep every ``stride``-th image (of those inside the joint-state span).
        max_frames: write at most this many frames.
        distortion: "undistort" images with the CameraInfo's D (default), or "ignore" it.
        rgb_format: the recording's image files, "png" (lossless, default) or "jpeg" (quality 95).
        force: replace an existing recording at ``out`` (checked before the bag is read, as is that
            ``out`` is none of the inputs, nor inside one: ``check_recording_target``).
        progress: show a tqdm progress bar.
        source: free text stored as ``meta.source``.

    Raises:
        RosbagImportError: anything about the bag, topics, messages, extrinsics or keypoints that
            prevents the import, in one line (e.g. a missing topic lists the bag's topics).
        OutputError: ``out`` must not be written (``check_recording_target``).
    """
    bag, notes = Path(bag), []
    ext_file = extrinsics if isinstance(extrinsics, (str, Path)) else None
    inputs = {"bag": bag, "extrinsics": ext_file, "keypoints": keypoints, "robot": None if robot == PANDA else robot}
    check_recording_target(out, force=force, inputs=inputs)  # before the bag is read
    if stride < 1 or (max_frames is not None and max_frames < 1):
        raise RosbagImportError("stride and max_frames must be >= 1")
    if distortion not in ("undistort", "ignore"):
        raise RosbagImportError(f"distortion must be 'undistort' or 'ignore', got {distortion!r}")
    if extrinsics is None:
        raise RosbagImportError("T_cam_base is unknown: pass an extrinsics file (TOML/JSON with T_cam_base)")
    try:
        ext = extrinsics if isinstance(extrinsics, Extrinsics) else load_extrinsics(extrinsics)
    except CalibrationError as e:
        raise RosbagImportError(str(e)) from None
    if keypoints is None and robot != PANDA:
        raise RosbagImportError("a URDF robot needs its keypoint spec (keypoints=FILE / --keypoints FILE)")
    robot = robot if robot == PANDA else str(Path(robot).expanduser().resolve())  # replayable from any cwd
    from ..robot.model import RobotModel

    model = None if joint_names is not None else RobotModel.from_name(robot)
    names = tuple(joint_names) if model is None else model.actuated_joint_names
    keypoints_toml = _keypoints_text(keypoints, model)
    joint_map, joint_defaults = dict(joint_map or {}), {k: float(v) for k, v in (joint_defaults or {}).items()}
    unknown = sorted((set(joint_map) | set(joint_defaults)) - set(names))
    if unknown:
        raise RosbagImportError(
            f"joint {unknown[0]!r} (in joint_map/joint_defaults) is not one of the robot's joints {list(names)}"
        )

    reader = _open_reader(bag)
    with contextlib.closing(reader):
        img_conns = _connections(reader, image_topic, ("sensor_msgs/Image", "sensor_msgs/CompressedImage"), "image")
        joint_conns = _connections(reader, joint_topic, ("sensor_msgs/JointState",), "joint")
        info_conns = (
            _connections(reader, camera_info_topic, ("sensor_msgs/CameraInfo",), "camera info")
            if camera_info_topic
            else []
        )

        # pass 1: joint samples, first CameraInfo, image stamps (images deserialized, not decoded)
        raw: dict[str, list[tuple[int, float]]] = {}
        for conn, t_bag, data in reader.messages(connections=joint_conns):
            msg = reader.deserialize(data, conn.msgtype)
            t = stamp_ns(msg, t_bag)
            for n, p in zip(msg.name, np.asarray(msg.position, dtype=np.float64)):
                raw.setdefault(str(n), []).append((t, float(p)))
        ci = None
        # (an empty connection list means "all topics" to rosbags: never pass one)
        for conn, _, data in reader.messages(connections=info_conns) if info_conns else ():
            ci = reader.deserialize(data, conn.msgtype)
            break
        if info_conns and ci is None:
            raise RosbagImportError(f"camera info topic {camera_info_topic!r} has no messages")
        img_t = np.array(
            [
                stamp_ns(reader.deserialize(data, c.msgtype), tb)
                for c, tb, data in reader.messages(connections=img_conns)
            ],
            dtype=np.int64,
        )
        if img_t.size == 0:
            raise RosbagImportError(f"image topic {image_topic!r} has no messages")

        t_ref = int(img_t.min())  # float64 seconds relative to a nearby reference keep ns precision
        samples = _joint_series(raw, names, joint_map, joint_defaults, joint_topic, t_ref)
        lo = max(s[0][0] for s in samples.values()) if samples else -np.inf
        hi = min(s[0][-1] for s in samples.values()) if samples else np.inf

        t_s = (img_t - t_ref) / 1e9
        order = np.argsort(img_t, kind="stable")  # bag order is receive order; frames go by stamp
        inside = order[(t_s[order] >= lo) & (t_s[order] <= hi)]
        dropped = int(img_t.size - inside.size)
        keep = inside[::stride][:max_frames]
        if keep.size == 0:
            raise RosbagImportError(f"none of the {img_t.size} images lies inside the joint-state time span")
        if dropped:
            notes.append(f"{dropped} of {img_t.size} images outside the joint-state time span dropped")
        q = interpolate_joints(t_s[keep], samples, names)

        camera, undistort = _camera(ci, ext, reader, img_conns, distortion, notes)
        spacing = np.diff(t_s[keep])
        fps = float(1.0 / np.median(spacing)) if spacing.size and np.median(spacing) > 0 else FALLBACK_FPS
        meta = RecordingMeta(
            camera=camera,
            fps=fps,
            joint_names=names,
            robot=robot,
            keypoints_toml=keypoints_toml,
            seg_labels={},
            has_rel=False,
            has_gt=False,
            has_seg=False,
            source=source,
        )

        # pass 2: decode and write the kept images in time order
        rank = {int(i): k for k, i in enumerate(keep)}
        pending: dict[int, np.ndarray] = {}
        t0 = float(t_s[keep[0]])
        from tqdm import tqdm

        with (
            RecordingWriter(out, meta, force=force, rgb_format=rgb_format) as writer,
            tqdm(total=keep.size, desc="import", unit="frame", disable=not progress) as bar,
        ):
            for i, (conn, _, data) in enumerate(reader.messages(connections=img_conns)):
                if i not in rank:
                    continue
                rgb = decode_image(reader.deserialize(data, conn.msgtype), conn.msgtype)
                if rgb.shape[:2] != (camera.height, camera.width):
                    raise RosbagImportError(
                        f"image {i} is {rgb.shape[1]}x{rgb.shape[0]}, camera is {camera.width}x{camera.height}"
                    )
                pending[rank[i]] = undistort(rgb) if undistort else rgb
                while writer.num_frames in pending:  # stamps may be out of bag order: write in rank order
                    k = writer.num_frames
                    writer.append(Frame(index=k, t=float(t_s[keep[k]]) - t0, rgb=pending.pop(k), q=q[k], camera=camera))
                    bar.update(1)
                if writer.num_frames == keep.size:
                    break
    return ImportReport(
        path=Path(out),
        num_frames=int(keep.size),
        images_in_bag=int(img_t.size),
        dropped_outside=dropped,
        fps=fps,
        camera=camera,
        notes=tuple(notes),
    )


def _camera(
    ci: Any,
    ext: Extrinsics,
    reader: Any,
    img_conns: list[Any],
    distortion: Literal["undistort", "ignore"],
    notes: list[str],
) -> tuple[PinholeCamera, Callable[[np.ndarray], np.ndarray] | None]:
    """The fixed camera (K and size from CameraInfo or the extrinsics file) and the undistorter."""
    if ci is None and ext.K is None:
        raise RosbagImportError(
            "no intrinsics: give --camera-info-topic, or K (and width/height) in the extrinsics file"
        )
    w = h = K_ci = None
    if ci is not None:
        K = K_ci = np.asarray(getattr(ci, "K", getattr(ci, "k", None)), dtype=np.float64).reshape(3, 3)
        w, h = int(ci.width) or None, int(ci.height) or None
        if ext.K is not None:
            notes.append("K from the extrinsics file (overrides the CameraInfo's)")
            K = ext.K
        elif not (K[0, 0] > 0 and K[1, 1] > 0):
            raise RosbagImportError(
                "CameraInfo K has no focal length (uncalibrated camera); give K in the extrinsics file"
            )
    else:
        K = ext.K
    w, h = ext.width or w, ext.height or h
    if w is None or h is None:  # size from the first image
        for conn, _, data in reader.messages(connections=img_conns):
            rgb = decode_image(reader.deserialize(data, conn.msgtype), conn.msgtype)
            h, w = rgb.shape[:2]
            break
    try:
        camera = PinholeCamera(K=K, width=w, height=h, T_cam_base=ext.T_cam_base)
    except ValueError as e:
        raise RosbagImportError(f"camera: {e}") from None
    undistort = undistorter(ci, K_ci, K, w, h, distortion, notes) if ci is not None else None
    return camera, undistort


def parse_assignments(items: Sequence[str], what: str, convert: Callable[[str], Any] = str) -> dict[str, Any]:
    """["a=1", "b=2"] -> {"a": convert("1"), ...}; for ``--joint-map`` and ``--joint-default``."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key or not value:
            raise RosbagImportError(f"{what}: expected NAME=VALUE, got {item!r}")
        try:
            out[key] = convert(value)
        except ValueError:
            raise RosbagImportError(f"{what}: {item!r}: bad value") from None
        if isinstance(out[key], float) and not math.isfinite(out[key]):
            raise RosbagImportError(f"{what}: {item!r}: not finite")
    return out
