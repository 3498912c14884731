"""Soak: the app replays 500 small frames, 5 % of them damaged, to two connected clients, to the end.

Every good frame is drawn, in order, and sent; each bad frame costs exactly that frame and one log
line; both clients receive the frames (the numbers panel names each frame drawn), never a bad one; the
process's memory stays flat: its resident size at the end against that after the first fifth of the
replay (a ratio within the run).
"""

from __future__ import annotations

import asyncio
import logging
import re
import threading
from pathlib import Path

import pytest
from support import CORRUPTIONS, corrupt_frame, make_recording

N = 500
BAD = tuple(range(7, N, 20))
"""25 damaged frames (5 %), each kind of ``support.CORRUPTIONS`` in turn."""
FRAME_LINE = re.compile(r"\*\*frame\*\* (\d+)/500")


@pytest.fixture(scope="module")
def soak_recording(tmp_path_factory) -> Path:
    rec = make_recording(tmp_path_factory.mktemp("soak") / "rec", frames=N, width=64, height=48)
    kinds = list(CORRUPTIONS)
    for n, i in enumerate(BAD):
        corrupt_frame(rec, i, kinds[n % len(kinds)])
    return rec


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096


def client(port: int, stop: threading.Event, ready: threading.Event, frames: set[int]) -> None:
    """A websocket client like the browser's: collects the frame numbers the numbers panel shows."""
    import msgspec
    import viser
    import websockets
    import zstandard

    def decode(raw: bytes) -> list[dict]:
        inner_len, comp_len = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
        inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + comp_len], max_output_size=inner_len)
        return list(msgspec.msgpack.decode(inner)["messages"])

    async def main() -> None:
        async with websockets.connect(
            f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None
        ) as ws:
            ready.set()
            while not stop.is_set():
                try:
                    raw = await asyncio.wait_for(ws.recv(), timeout=0.2)
                except TimeoutError:
                    continue
                for m in decode(raw):
                    if m.get("type") != "GuiUpdateMessage":
                        continue
                    for value in m.get("updates", {}).values():  # the markdown's content
                        if isinstance(value, str) and (hit := FRAME_LINE.search(value)):
                            frames.add(int(hit.group(1)) - 1)

    asyncio.run(main())


def test_soak_500_frames_5_percent_bad_two_clients(soak_recording, caplog, monkeypatch):
    from kinedepth_viz.app.server import App
    from kinedepth_viz.app.session import ReplaySession

    monkeypatch.delenv("KINEDEPTH_VIZ_DEBUG", raising=False)
    caplog.set_level(logging.WARNING)
    s = ReplaySession.open(soak_recording, mesh_kind="collision")
    app = App(s, port=0, robot_meshes="collision")
    drawn: list[int] = []
    update = app.scene.update

    def recording_update(res, *args, **kwargs):
        drawn.append(res.index)
        return update(res, *args, **kwargs)

    app.scene.update = recording_update
    stop = threading.Event()
    seen: tuple[set[int], set[int]] = (set(), set())
    readies = (threading.Event(), threading.Event())
    clients = [threading.Thread(target=client, args=(app.port, stop, r, f)) for r, f in zip(readies, seen)]
    rss: dict[int, int] = {}

    def sample() -> None:
        while not stop.is_set():
            rss[app.frames_shown + app.frames_skipped] = rss_bytes()
            stop.wait(0.1)

    sampler = threading.Thread(target=sample, daemon=True)
    try:
        for t in clients:
            t.start()
        assert all(r.wait(30) for r in readies), "a client did not connect"
        app.state.set_loop(False)
        assert app.tuner.wait(1, timeout=120) is not None  # the opening re-run, before playback
        sampler.start()
        loop = threading.Thread(target=app.run, kwargs={"max_frames": N}, daemon=True)
        loop.start()
        loop.join(timeout=150)
        assert not loop.is_alive(), "the replay did not reach the end"
        stop.wait(1.0)  # let the last frames' messages arrive
    finally:
        stop.set()
        for t in clients:
            t.join(timeout=30)
        app.stop()
    good = sorted(set(range(N)) - set(BAD))
    assert (app.frames_shown, app.frames_skipped, app.frames_failed) == (N - len(BAD), len(BAD), 0)
    assert drawn == good  # every good frame drawn once, in order; no bad one
    for frames in seen:
        # viser coalesces a property's pending updates (the newest wins), so a client a window behind
        # misses an intermediate frame; none of the bad ones ever reaches it, the last good one does
        assert frames <= set(good) and good[-1] in frames, sorted(frames - set(good))
        # how many are coalesced depends on the machine's load (0-5 of 475 measured alone, 31 with two
        # benchmark workers on the same 2 cores): no count is asserted, only that frames kept arriving
        # through the whole replay (some frame of every tenth of it)
        tenths = {good.index(i) * 10 // len(good) for i in frames}
        assert tenths == set(range(10)), f"no frame reached a client in tenths {sorted(set(range(10)) - tenths)}"
    lines = [r for r in caplog.records if r.name.startswith("kinedepth_viz") and r.levelno >= logging.WARNING]
    assert sorted(int(r.getMessage().split(":")[0].split()[1]) for r in lines) == list(BAD), [
        r.getMessage() for r in lines
    ]
    assert all(r.exc_info is None and "\n" not in r.getMessage() for r in lines)
    early = min((k for k in rss if k >= N // 5), default=None)
    assert early is not None and rss, rss
    ratio = rss[max(rss)] / rss[early]
    assert ratio < 1.1, f"resident memory grew by {100 * (ratio - 1):.0f} % from frame {early} to the end"
