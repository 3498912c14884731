"""``serve`` under adversarial clients: memory over connect/disconnect cycles, malformed messages.

One ``kinedepth-viz serve`` process (the real CLI, on a tiny recording) per module; clients are plain
websocket connections from this process, speaking viser's protocol (subprotocol ``viser-v<version>``).
Its RSS is read from ``/proc/<pid>/statm`` and compared within the run (warm-up vs end), never against
an absolute number; its stderr goes to a file the tests read.
"""

from __future__ import annotations

import asyncio
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec
import pytest
from support import REPO_ROOT, decode_viser_window, make_recording

viser = pytest.importorskip("viser")
websockets = pytest.importorskip("websockets")

SUBPROTOCOL = f"viser-v{viser.__version__}"
CAMERA = msgspec.msgpack.encode(
    {
        "type": "ViewerCameraMessage",
        "wxyz": (1.0, 0.0, 0.0, 0.0),
        "position": (0.0, 0.0, 2.0),
        "fov": 1.0,
        "near": 0.01,
        "far": 100.0,
        "image_height": 480,
        "image_width": 640,
        "look_at": (0.0, 0.0, 0.0),
        "up_direction": (0.0, 0.0, 1.0),
    }
)
"""What a browser sends first: the server registers the client (``get_clients``) on it."""


@dataclass
class Served:
    proc: subprocess.Popen
    port: int
    stderr: Path

    def rss_mb(self) -> float:
        pages = int(Path(f"/proc/{self.proc.pid}/statm").read_text().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20

    def settled_rss_mb(self, seconds: float = 7.0) -> float:
        """The lowest RSS over ``seconds`` (the server returns memory at most every 5 s, checked each second)."""
        low = self.rss_mb()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            time.sleep(0.25)
            low = min(low, self.rss_mb())
        return low

    def stderr_lines(self) -> list[str]:
        return self.stderr.read_text().splitlines()


@pytest.fixture(scope="module")
def served(tmp_path_factory) -> Served:
    if not Path("/proc/self/statm").exists():
        pytest.skip("reads RSS from /proc")
    tmp = tmp_path_factory.mktemp("adv_server")
    rec = make_recording(tmp / "rec", frames=8)
    env = {k: v for k, v in os.environ.items() if k != "KINEDEPTH_VIZ_DEBUG"}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")])
    err_path = tmp / "stderr.txt"
    with open(err_path, "w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "kinedepth_viz.cli.main", "serve", "--data", str(rec), "--port", "0"],
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
            env=env,
            cwd=tmp,
        )
    port = None
    deadline = time.monotonic() + 180
    while port is None and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith("KineDepth-Viz: http://"):
            port = int(line.split()[1].rsplit(":", 1)[1])
    if port is None:
        proc.kill()
        pytest.fail(f"serve did not start: {err_path.read_text()[-2000:]}")
    threading.Thread(target=proc.stdout.read, daemon=True).start()  # drain: never block the server
    yield Served(proc, port, err_path)
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)


async def _session(
    port: int, *, send: list[bytes | str] = (), camera: bool = True, scene: bool = True, listen_s: float = 0.0
) -> list:
    """One connection: receive the first window (``scene``: up to viser's end-of-replay marker), optionally
    register, send, listen; close. Returns the messages received."""
    msgs: list = []
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None) as ws:
        msgs += decode_viser_window(await asyncio.wait_for(ws.recv(), timeout=30))
        while scene and not any(m.get("type") == "ReplayDoneMessage" for m in msgs):
            msgs += decode_viser_window(await asyncio.wait_for(ws.recv(), timeout=30))
        if camera:
            await ws.send(CAMERA)
        try:
            for payload in send:
                await ws.send(payload)
            end = time.monotonic() + listen_s
            while (left := end - time.monotonic()) > 0:
                msgs += decode_viser_window(await asyncio.wait_for(ws.recv(), timeout=left))
        except (TimeoutError, websockets.exceptions.ConnectionClosed):
            pass
    return msgs


def _cycles(port: int, n: int) -> None:
    """``n`` connect/disconnect cycles, every other one registering like a browser; each waits for the
    first window of the scene (not decoded: the client's own cost)."""

    async def main() -> None:
        for i in range(n):
            async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None) as ws:
                if i % 2 == 0:
                    await ws.send(CAMERA)
                await asyncio.wait_for(ws.recv(), timeout=30)

    asyncio.run(main())


# ----------------------------------------------------------------------------- memory
CYCLES = int(os.environ.get("KINEDEPTH_TEST_CYCLES", 1000))
WARMUP = 100


def test_memory_is_flat_over_connect_disconnect_cycles(served):
    """RSS after 1000 cycles is within 10 % of RSS after the first 100 (it grew ~15 % before the fix)."""
    _cycles(served.port, WARMUP)
    warm = served.settled_rss_mb()
    _cycles(served.port, CYCLES - WARMUP)
    end = served.settled_rss_mb()
    assert served.proc.poll() is None, "the server died"
    assert end <= 1.10 * warm, f"RSS {warm:.0f} MB after {WARMUP} cycles, {end:.0f} MB after {CYCLES}"
    assert not any("Traceback" in line for line in served.stderr_lines())


# ----------------------------------------------------------------------------- malformed messages
def _enc(obj) -> bytes:
    return msgspec.msgpack.encode(obj)


MALFORMED = {
    "garbage bytes": b"\x00\xffgarbage\xc1\xc1",
    "a text frame": "hello",
    "msgpack, not a map": _enc(5),
    "a map without a type": _enc({"a": 1}),
    "an unknown message type": _enc({"type": "NoSuchMessage"}),
    "a known type without its fields": _enc({"type": "ViewerCameraMessage"}),
}


def _uuid_of(msgs: list, label: str) -> str:
    return next(m["uuid"] for m in msgs if m.get("type") == "GuiSliderMessage" and m["props"]["label"] == label)


def test_malformed_messages_log_one_line_each_and_the_server_keeps_serving(served):
    scene = asyncio.run(_session(served.port))
    tau = _uuid_of(scene, "τ")
    cases = dict(MALFORMED)
    cases["a slider value of the wrong type"] = _enc(
        {"type": "GuiUpdateMessage", "uuid": tau, "updates": {"value": "x"}}
    )
    cases["a GUI update of a property that does not exist"] = _enc(
        {"type": "GuiUpdateMessage", "uuid": tau, "updates": {"nope": 1}}
    )
    before = len(served.stderr_lines())
    for name, payload in cases.items():
        asyncio.run(_session(served.port, send=[payload], camera=False))
        time.sleep(1.1)  # past the rate limit: each case gets its own line
        new = served.stderr_lines()[before:]
        assert len(new) == 1 and "client" in new[0], (name, new)
        before += 1
    # a GUI update of no element is dropped by viser without a word
    asyncio.run(_session(served.port, send=[_enc({"type": "GuiUpdateMessage", "uuid": "no", "updates": {}})]))
    assert served.proc.poll() is None
    # a good client is still served: the whole scene, then a stream of frames
    msgs = asyncio.run(_session(served.port, listen_s=1.5))
    assert any(m.get("type") == "ThemeConfigurationMessage" for m in msgs)
    assert sum(m.get("type") == "SceneNodeUpdateMessage" for m in msgs) >= 2


def test_a_flood_of_malformed_messages_is_rate_limited(served):
    before = len(served.stderr_lines())
    t0 = time.monotonic()

    async def flood() -> None:
        for _ in range(100):
            await _session(served.port, send=[b"\xc1" * 64], camera=False, scene=False)
        await _session(served.port, send=[b"\x00\xff"] * 200, camera=True)

    asyncio.run(flood())
    time.sleep(1.5)
    took = time.monotonic() - t0
    new = served.stderr_lines()[before:]
    assert 1 <= len(new) <= took / 1.0 + 1, f"{len(new)} lines in {took:.1f} s"
    assert not any("Traceback" in line or line.startswith("  ") for line in new)
    assert any("more since the last line" in line for line in new), new
    assert served.proc.poll() is None


def test_a_forged_out_of_range_slider_value_is_clamped_for_every_client(served):
    """1e308 on an integer slider once became int(1e308), which no message carries: every later client was dropped."""
    from kinedepth_viz.app.config import TAU_RANGE

    scene = asyncio.run(_session(served.port))
    for label in ("τ", "Max points", "Frame"):
        uuid = _uuid_of(scene, label)
        forged = _enc({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": 1e308}})
        asyncio.run(_session(served.port, send=[forged], camera=False))  # not registered: no callback runs
        asyncio.run(_session(served.port, send=[forged], camera=True, listen_s=0.3))  # registered: written back
    msgs = asyncio.run(_session(served.port, listen_s=1.0))  # a later client gets the scene and frames
    assert sum(m.get("type") == "SceneNodeUpdateMessage" for m in msgs) >= 2
    tau = _uuid_of(scene, "τ")
    values = [m["value"] for m in msgs if m.get("type") == "GuiSliderMessage" and m["uuid"] == tau]
    values += [
        m["updates"]["value"]
        for m in msgs
        if m.get("type") == "GuiUpdateMessage" and m["uuid"] == tau and "value" in m["updates"]  # not "disabled"
    ]
    assert values and values[-1] == TAU_RANGE[1], values  # clamped to the slider's range
    assert served.proc.poll() is None


# ----------------------------------------------------------------------------- the filter alone
def _record(logger: str, msg: str, exc: BaseException) -> logging.LogRecord:
    return logging.LogRecord(logger, logging.ERROR, __file__, 1, msg, (), (type(exc), exc, exc.__traceback__))


def _viser_error() -> BaseException:
    from viser.infra import Message

    try:
        Message.deserialize(b"\xc1")
    except Exception as exc:  # noqa: BLE001
        return exc
    raise AssertionError("no error")


def test_the_filter_shortens_rate_limits_and_counts(monkeypatch):
    from kinedepth_viz.app.client_guard import MalformedMessageLog

    f = MalformedMessageLog(every_s=3600.0, debug=False)
    other = _record("asyncio", "something else", ValueError("not from viser"))
    assert f.filter(other) and other.exc_info is not None  # not viser's: untouched
    first = _record("websockets.server", "connection handler failed", _viser_error())
    assert f.filter(first) and first.exc_info is None and "\n" not in first.getMessage()
    assert "client ?" in first.getMessage() and "DecodeError" in first.getMessage()
    for _ in range(5):
        assert not f.filter(_record("asyncio", "Task exception was never retrieved", _viser_error()))
    assert f.count == 6 and f.held_back == 5
    f.every_s = 0.0
    last = _record("asyncio", "Task exception was never retrieved", _viser_error())
    assert f.filter(last) and "5 more since the last line" in last.getMessage()
    # KINEDEPTH_VIZ_DEBUG=1 keeps the traceback
    monkeypatch.setenv("KINEDEPTH_VIZ_DEBUG", "1")
    dbg = _record("websockets.server", "connection handler failed", _viser_error())
    assert MalformedMessageLog().filter(dbg) and dbg.exc_info is not None


def test_memory_trim_runs_a_pass_after_a_client_left_and_waits_its_gap():
    from kinedepth_viz.app.client_guard import MemoryTrim

    m = MemoryTrim(check_s=3600.0, every_s=3600.0)  # its own thread stays asleep: polled by hand
    try:
        m.client_left()
        ran = m.poll()
        assert ran == (m.passes == 1)  # False only where there is no malloc_trim or no /proc
        m.client_left()
        assert m.poll() is False  # within every_s of the last pass
    finally:
        m.stop()
