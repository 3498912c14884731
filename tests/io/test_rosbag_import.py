"""Tests of the ROS bag importer on ROS1 and ROS2 bags written with rosbags' own writers: image
content (raw exact, PNG exact, JPEG close), joint interpolation against hand-computed values, the
joint-state span, intrinsics/extrinsics, undistortion geometry, and one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from kinedepth_viz.cli.main import run
from kinedepth_viz.io.calibration import CalibrationError, load_extrinsics
from kinedepth_viz.io.outputs import OutputError
from kinedepth_viz.io.recording.reader import Recording
from kinedepth_viz.io.ros_messages import RosbagImportError, interpolate_joints
from kinedepth_viz.io.rosbag import import_rosbag

W, H = 16, 12
K = np.array([[20.0, 0, 7.5], [0, 21.0, 5.5], [0, 0, 1]])
T_CAM_BASE = np.array([[1.0, 0, 0, 0.1], [0, -1, 0, 0.2], [0, 0, -1, 1.5], [0, 0, 0, 1]])
T0 = 1_000_000_000_000  # 1000 s in ns: stamps far from 0, like real ROS time
IMG_T = [T0 - 50_000_000 + 100_000_000 * k for k in range(11)]  # 999.95 .. 1000.95 s at 10 Hz
ARM_T = [T0 + 40_000_000 * k for k in range(21)]  # 1000.00 .. 1000.80 s at 25 Hz
FING_T = [T0 + 10_000_000 + 140_000_000 * k for k in range(7)]  # 1000.01 .. 1000.85 s at ~7 Hz
KEPT = [k for k, t in enumerate(IMG_T) if max(ARM_T[0], FING_T[0]) <= t <= min(ARM_T[-1], FING_T[-1])]
NAMES = ("j1", "j2", "finger")


def arm_q(t_ns: int) -> tuple[float, float]:
    s = (t_ns - T0) / 1e9
    return 0.3 + 2.0 * s, float(np.sin(7.0 * s))  # j1 linear in time, j2 not


def finger_q(t_ns: int) -> float:
    return 0.01 + 0.02 * ((t_ns - T0) / 1e9) ** 2


def image(k: int) -> np.ndarray:
    return np.random.default_rng(k).integers(0, 256, (H, W, 3), dtype=np.uint8)


def write_bag(
    path: Path,
    ros: int,
    *,
    kind: str = "raw",
    encoding: str = "rgb8",
    info: bool = True,
    zero_stamps: bool = False,
    D: list[float] | None = None,
    images: list[np.ndarray] | None = None,
    K_info: np.ndarray = K,
    mcap: bool = False,
    reverse_arrival: bool = False,
) -> Path:
    """A bag with images on /cam/image, split joint states on /joint_states, CameraInfo on /cam/info."""
    ts = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    Ty = ts.types
    ser = ts.serialize_ros1 if ros == 1 else ts.serialize_cdr
    images = images if images is not None else [image(k) for k in range(len(IMG_T))]
    hgt, wid = images[0].shape[:2]

    def header(t_ns: int):
        st = 0 if zero_stamps else t_ns
        stamp = Ty["builtin_interfaces/msg/Time"](sec=st // 10**9, nanosec=st % 10**9)
        extra = {"seq": 0} if ros == 1 else {}
        return Ty["std_msgs/msg/Header"](stamp=stamp, frame_id="cam", **extra)

    msgs = []  # (topic, msgtype, bag time, message)
    arrival = IMG_T[::-1] if reverse_arrival else IMG_T  # bag (receive) time of each image
    for t, t_bag, rgb in zip(IMG_T, arrival, images):
        if kind == "raw":
            ch = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}.get(encoding, 2)
            conv = {
                "bgr8": cv2.COLOR_RGB2BGR,
                "mono8": cv2.COLOR_RGB2GRAY,
                "rgba8": cv2.COLOR_RGB2RGBA,
                "bgra8": cv2.COLOR_RGB2BGRA,
            }.get(encoding)
            px = rgb if conv is None else cv2.cvtColor(rgb, conv)
            step = wid * ch + 3  # padded rows, as some drivers send
            buf = np.zeros((hgt, step), np.uint8)
            buf[:, : wid * ch] = px.reshape(hgt, -1)[:, : wid * ch] if ch != 2 else 7
            m = Ty["sensor_msgs/msg/Image"](
                header=header(t), height=hgt, width=wid, encoding=encoding, is_bigendian=0, step=step, data=buf.ravel()
            )
            msgs.append(("/cam/image", "sensor_msgs/msg/Image", t_bag, m))
        else:
            ok, enc = cv2.imencode(".png" if kind == "png" else ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            m = Ty["sensor_msgs/msg/CompressedImage"](header=header(t), format=kind, data=enc.ravel())
            msgs.append(("/cam/image", "sensor_msgs/msg/CompressedImage", t_bag, m))
    JS = Ty["sensor_msgs/msg/JointState"]
    for t in ARM_T:  # arm joints in another order than the robot's
        a, b = arm_q(t)
        msgs.append(
            (
                "/joint_states",
                "sensor_msgs/msg/JointState",
                t + 3_000_000,
                JS(
                    header=header(t),
                    name=["j2", "j1"],
                    position=np.array([b, a]),
                    velocity=np.zeros(0),
                    effort=np.zeros(0),
                ),
            )
        )
    for t in FING_T:  # the gripper published separately on the same topic
        msgs.append(
            (
                "/joint_states",
                "sensor_msgs/msg/JointState",
                t,
                JS(
                    header=header(t),
                    name=["finger"],
                    position=np.array([finger_q(t)]),
                    velocity=np.zeros(0),
                    effort=np.zeros(0),
                ),
            )
        )
    if info:
        CI, roi = Ty["sensor_msgs/msg/CameraInfo"], Ty["sensor_msgs/msg/RegionOfInterest"]
        d = np.array(D or [0.0] * 5)
        fields = (
            dict(D=d, K=K_info.ravel(), R=np.eye(3).ravel(), P=np.zeros(12))
            if ros == 1
            else dict(d=d, k=K_info.ravel(), r=np.eye(3).ravel(), p=np.zeros(12))
        )
        msgs.append(
            (
                "/cam/info",
                "sensor_msgs/msg/CameraInfo",
                T0,
                CI(
                    header=header(T0),
                    height=hgt,
                    width=wid,
                    distortion_model="plumb_bob",
                    binning_x=0,
                    binning_y=0,
                    roi=roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
                    **fields,
                ),
            )
        )
    msgs.sort(key=lambda m: m[2])  # a bag is in receive-time order
    writer = (
        Writer1(path)
        if ros == 1
        else Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3)
    )
    with writer as w:
        conns = {}
        for topic, typ, t, m in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], t, ser(m, typ))
    return path


@pytest.fixture
def ext_file(tmp_path: Path) -> Path:
    p = tmp_path / "ext.json"
    p.write_text(json.dumps({"T_cam_base": T_CAM_BASE.tolist()}))
    return p


def do_import(bag: Path, out: Path, ext: Path, **kw) -> Recording:
    kw.setdefault("camera_info_topic", "/cam/info")
    kw.setdefault("joint_names", NAMES)
    import_rosbag(bag, out, image_topic="/cam/image", joint_topic="/joint_states", extrinsics=ext, progress=False, **kw)
    return Recording.open(out)


def hand_interp(t_ns: int, times: list[int], values: list[float]) -> float:
    """Linear interpolation between the two bracketing samples, written out."""
    for a, b, va, vb in zip(times, times[1:], values, values[1:]):
        if a <= t_ns <= b:
            return va + (vb - va) * (t_ns - a) / (b - a)
    raise AssertionError("outside")


@pytest.mark.parametrize("ros", [1, 2, "mcap"])
def test_raw_images_joints_camera(tmp_path: Path, ext_file: Path, ros: int | str) -> None:
    bag = write_bag(tmp_path / ("in.bag" if ros == 1 else "in_ros2"), 1 if ros == 1 else 2, mcap=ros == "mcap")
    if ros == "mcap":  # the storage file itself also names the bag
        (bag,) = bag.glob("*.mcap")
    rec = do_import(bag, tmp_path / "rec", ext_file)
    assert len(rec) == len(KEPT) == 8  # 999.95, 1000.85, 1000.95 lie outside the joint span
    np.testing.assert_array_equal(rec.camera.K, K)
    np.testing.assert_array_equal(rec.camera.T_cam_base, T_CAM_BASE)
    assert (rec.camera.width, rec.camera.height) == (W, H)
    assert not (rec.meta.has_rel or rec.meta.has_gt or rec.meta.has_seg)
    assert rec.meta.joint_names == NAMES and rec.meta.fps == pytest.approx(10.0)
    arm_vals = [arm_q(t) for t in ARM_T]
    for i, k in enumerate(KEPT):
        f = rec[i]
        t = IMG_T[k]
        np.testing.assert_array_equal(f.rgb, image(k))
        assert f.t == pytest.approx((t - IMG_T[KEPT[0]]) / 1e9, abs=1e-9)
        assert f.q[0] == pytest.approx(arm_q(t)[0], abs=1e-9)  # linear joint: exact in closed form
        assert f.q[1] == pytest.approx(hand_interp(t, ARM_T, [v[1] for v in arm_vals]), abs=1e-9)
        assert f.q[2] == pytest.approx(hand_interp(t, FING_T, [finger_q(s) for s in FING_T]), abs=1e-12)


@pytest.mark.parametrize("encoding", ["bgr8", "mono8", "rgba8", "bgra8"])
def test_raw_encodings(tmp_path: Path, ext_file: Path, encoding: str) -> None:
    rec = do_import(write_bag(tmp_path / "in.bag", 1, encoding=encoding), tmp_path / "rec", ext_file, max_frames=2)
    want = image(KEPT[1])
    if encoding == "mono8":
        want = cv2.cvtColor(cv2.cvtColor(want, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB)
    np.testing.assert_array_equal(rec[1].rgb, want)


@pytest.mark.parametrize("ros", [1, 2])
def test_compressed_png_exact_jpeg_close(tmp_path: Path, ext_file: Path, ros: int) -> None:
    smooth = [np.full((H, W, 3), (10 * k, 100, 200 - 10 * k), np.uint8) for k in range(len(IMG_T))]
    png = do_import(
        write_bag(tmp_path / "p.bag" if ros == 1 else tmp_path / "p2", ros, kind="png"), tmp_path / "rp", ext_file
    )
    for i, k in enumerate(KEPT):
        np.testing.assert_array_equal(png[i].rgb, image(k))
    jpg = do_import(
        write_bag(tmp_path / "j.bag" if ros == 1 else tmp_path / "j2", ros, kind="jpeg", images=smooth),
        tmp_path / "rj",
        ext_file,
    )
    for i, k in enumerate(KEPT):
        assert np.abs(jpg[i].rgb.astype(int) - smooth[k]).max() <= 8


def test_stride_max_frames_and_bag_time_fallback(tmp_path: Path, ext_file: Path) -> None:
    bag = write_bag(tmp_path / "z2", 2, zero_stamps=True)
    rec = do_import(bag, tmp_path / "rec", ext_file, stride=2, max_frames=3)
    # zero stamps: bag times are used; arm messages arrive 3 ms after their (zeroed) stamp
    arm_bag = [t + 3_000_000 for t in ARM_T]
    kept = [k for k, t in enumerate(IMG_T) if max(arm_bag[0], FING_T[0]) <= t <= min(arm_bag[-1], FING_T[-1])]
    assert len(rec) == 3
    for i, k in enumerate(kept[::2][:3]):
        np.testing.assert_array_equal(rec[i].rgb, image(k))
        assert rec[i].q[0] == pytest.approx(arm_q(IMG_T[k] - 3_000_000)[0], abs=1e-9)
    assert rec.meta.fps == pytest.approx(5.0)
    with pytest.raises(OutputError, match="exists; pass force=True"):
        do_import(bag, tmp_path / "rec", ext_file)
    assert len(do_import(bag, tmp_path / "rec", ext_file, force=True)) == len(kept)


def test_frames_follow_stamps_not_arrival_order(tmp_path: Path, ext_file: Path) -> None:
    rec = do_import(write_bag(tmp_path / "r2", 2, reverse_arrival=True), tmp_path / "rec", ext_file)
    assert len(rec) == len(KEPT)
    for i, k in enumerate(KEPT):
        np.testing.assert_array_equal(rec[i].rgb, image(k))
        assert rec[i].q[0] == pytest.approx(arm_q(IMG_T[k])[0], abs=1e-9)


def test_intrinsics_from_file_without_camera_info(tmp_path: Path) -> None:
    K2 = K * [[1.5], [1.5], [1]]
    ext = tmp_path / "ext.toml"
    ext.write_text(f"T_base_cam = {np.linalg.inv(T_CAM_BASE).tolist()}\nK = {K2.tolist()}\n")
    rec = do_import(write_bag(tmp_path / "in.bag", 1, info=False), tmp_path / "rec", ext, camera_info_topic=None)
    np.testing.assert_allclose(rec.camera.T_cam_base, T_CAM_BASE, atol=1e-12)
    np.testing.assert_array_equal(rec.camera.K, K2)
    assert (rec.camera.width, rec.camera.height) == (W, H)  # from the first image


def test_undistortion_puts_points_at_pinhole_projection(tmp_path: Path, ext_file: Path) -> None:
    """Dots drawn at their distorted pixels (cv2.projectPoints with D) land on the ideal pinhole pixels."""
    w, h = 160, 120
    Kb = np.array([[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]])
    D = [-0.25, 0.08, 0.001, -0.002, 0.0]
    pts = np.array([[x, y, 1.0] for x in (-0.35, 0.0, 0.3) for y in (-0.25, 0.2)])
    dist_uv = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), Kb, np.array(D))[0][:, 0]
    ideal_uv = (pts @ Kb.T)[:, :2] / pts[:, 2:]
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.zeros((h, w), np.float64)
    for u, v in dist_uv:  # smooth blobs so bilinear resampling keeps their centroid
        img += 255 * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 1.2**2))
    rgb = np.repeat(np.clip(img, 0, 255).astype(np.uint8)[..., None], 3, axis=2)
    bag = write_bag(tmp_path / "d.bag", 1, D=D, images=[rgb] * len(IMG_T), K_info=Kb)
    out = do_import(bag, tmp_path / "rec", ext_file, max_frames=1)[0].rgb[..., 0].astype(float)
    for u, v in ideal_uv:
        win = (np.abs(xx - u) <= 4) & (np.abs(yy - v) <= 4)
        c = np.array([(xx * out)[win].sum(), (yy * out)[win].sum()]) / out[win].sum()
        assert np.hypot(*(c - [u, v])) < 0.3
    raw = do_import(bag, tmp_path / "raw", ext_file, max_frames=1, distortion="ignore")[0].rgb
    np.testing.assert_array_equal(raw, rgb)


def test_interpolate_joints_closed_form() -> None:
    s = {"a": (np.array([0.0, 1.0, 3.0]), np.array([0.0, 2.0, 0.0])), "b": (np.array([0.0, 4.0]), np.array([1.0, 5.0]))}
    q = interpolate_joints(np.array([0.5, 2.0, 3.0]), s, ["b", "a"])
    np.testing.assert_allclose(q, [[1.5, 1.0], [3.0, 1.0], [4.0, 0.0]])


# ----------------------------------------------------------------------------- errors
def test_unknown_topic_lists_available(tmp_path: Path, ext_file: Path) -> None:
    bag = write_bag(tmp_path / "in.bag", 1)
    with pytest.raises(
        RosbagImportError,
        match=r"'/nope' is not in the bag; topics: /cam/image \(sensor_msgs/Image\), "
        r"/cam/info \(sensor_msgs/CameraInfo\), /joint_states \(sensor_msgs/JointState\)",
    ):
        import_rosbag(
            bag,
            tmp_path / "r",
            image_topic="/nope",
            joint_topic="/joint_states",
            extrinsics=ext_file,
            joint_names=NAMES,
            progress=False,
        )
    with pytest.raises(RosbagImportError, match="has type sensor_msgs/JointState, expected sensor_msgs/Image"):
        import_rosbag(
            bag,
            tmp_path / "r",
            image_topic="/joint_states",
            joint_topic="/joint_states",
            extrinsics=ext_file,
            joint_names=NAMES,
            progress=False,
        )
    assert not (tmp_path / "r").exists()


def test_bad_bag_paths(tmp_path: Path, ext_file: Path) -> None:
    with pytest.raises(RosbagImportError, match="no such bag"):
        do_import(tmp_path / "missing.bag", tmp_path / "r", ext_file)
    (tmp_path / "empty").mkdir()
    with pytest.raises(RosbagImportError, match="cannot open bag"):
        do_import(tmp_path / "empty", tmp_path / "r", ext_file)


def test_unsupported_encoding_named(tmp_path: Path, ext_file: Path) -> None:
    with pytest.raises(RosbagImportError, match="encoding '16UC1' is not supported"):
        do_import(write_bag(tmp_path / "in.bag", 1, encoding="16UC1"), tmp_path / "r", ext_file)
    assert not (tmp_path / "r").exists() and not (tmp_path / "r.partial").exists()


def test_missing_joint_named_and_fixes(tmp_path: Path, ext_file: Path) -> None:
    bag = write_bag(tmp_path / "in2", 2)
    with pytest.raises(
        RosbagImportError,
        match=r"joint 'j7' is not in the '/joint_states' messages, which name "
        r"\['finger', 'j1', 'j2'\]",
    ):
        do_import(bag, tmp_path / "r", ext_file, joint_names=("j1", "j7"))
    rec = do_import(
        bag,
        tmp_path / "r",
        ext_file,
        joint_names=("j1", "j7", "grip"),
        joint_map={"j7": "j2"},
        joint_defaults={"grip": 0.04},
    )
    t = IMG_T[KEPT[0]]
    assert rec[0].q[2] == 0.04 and rec[0].q[0] == pytest.approx(arm_q(t)[0], abs=1e-9)
    assert len(rec) == len([k for k in range(len(IMG_T)) if ARM_T[0] <= IMG_T[k] <= ARM_T[-1]])  # no finger span


@pytest.mark.parametrize(
    "text, match",
    [
        ('{"K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}', "exactly one of T_cam_base or T_base_cam"),
        ('{"T_cam_base": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}', r"T_cam_base: expected shape \(4, 4\)"),
        ('{"T_cam_base": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}', "not a rigid transform"),
        (
            '{"T_cam_base": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "width": 1.5}',
            "width: expected a positive integer",
        ),
        ("{not json", "not valid JSON"),
    ],
)
def test_bad_extrinsics(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "e.json"
    p.write_text(text)
    with pytest.raises(CalibrationError, match=match):
        load_extrinsics(p)


def test_no_intrinsics_error(tmp_path: Path, ext_file: Path) -> None:
    with pytest.raises(RosbagImportError, match="no intrinsics"):
        do_import(write_bag(tmp_path / "in.bag", 1, info=False), tmp_path / "r", ext_file, camera_info_topic=None)


def test_cli_panda_defaults_and_one_line_errors(tmp_path: Path, ext_file: Path, capsys) -> None:
    ts = get_typestore(Stores.ROS1_NOETIC)
    JS, Hd, Tm = (
        ts.types["sensor_msgs/msg/JointState"],
        ts.types["std_msgs/msg/Header"],
        ts.types["builtin_interfaces/msg/Time"],
    )
    panda = [f"panda_joint{i}" for i in range(1, 8)]
    with Writer1(tmp_path / "p.bag") as w:  # arm joints only: the finger comes from --joint-default
        cj = w.add_connection("/joint_states", JS.__msgtype__, typestore=ts)
        ci = w.add_connection("/img", "sensor_msgs/msg/Image", typestore=ts)
        for k in range(5):
            t = T0 + k * 100_000_000
            hd = Hd(seq=k, stamp=Tm(sec=t // 10**9, nanosec=t % 10**9), frame_id="")
            w.write(
                cj,
                t,
                ts.serialize_ros1(
                    JS(header=hd, name=panda, position=np.full(7, 0.1 * k), velocity=np.zeros(0), effort=np.zeros(0)),
                    JS.__msgtype__,
                ),
            )
            img = ts.types["sensor_msgs/msg/Image"](
                header=hd, height=H, width=W, encoding="rgb8", is_bigendian=0, step=3 * W, data=image(k).ravel()
            )
            w.write(ci, t, ts.serialize_ros1(img, "sensor_msgs/msg/Image"))
    ext = tmp_path / "ext.toml"
    ext.write_text(f"T_cam_base = {T_CAM_BASE.tolist()}\nK = {K.tolist()}\nwidth = {W}\nheight = {H}\n")
    argv = [
        "import-rosbag",
        str(tmp_path / "p.bag"),
        "--image-topic",
        "/img",
        "--joint-topic",
        "/joint_states",
        "--extrinsics",
        str(ext),
        "--out",
        str(tmp_path / "rec"),
        "--no-progress",
    ]
    assert run(argv) == 1
    assert capsys.readouterr().err.strip().count("\n") == 0  # one line: the missing finger joint
    assert run([*argv, "--joint-default", "panda_finger_joint1=0.02"]) == 0
    rec = Recording.open(tmp_path / "rec")
    assert rec.meta.joint_names == (*panda, "panda_finger_joint1") and rec.meta.robot == "panda"
    np.testing.assert_allclose(rec[3].q, [0.3] * 7 + [0.02])
    assert "import-rosbag" in rec.meta.source and "wrote 5 frames" in capsys.readouterr().err
    assert run([*argv, "--image-topic", "/x", "--force"]) == 1
    err = capsys.readouterr().err
    assert (
        err.startswith("kinedepth-viz: error: image topic '/x' is not in the bag; topics: /img")
        and err.count("\n") == 1
    )
