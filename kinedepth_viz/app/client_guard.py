"""What browser clients leave behind in the server: malformed messages and memory.

``ClientGuard`` runs beside each viser server of the app (``App``, ``LiveApp``):

- **Malformed client messages** (garbage bytes, wrong msgpack, an unknown message type, a value viser
  cannot cast) end in two places inside viser and websockets, each of which logs a full traceback: the
  connection's handler (the ``websockets.server`` logger, "connection handler failed"; the connection is
  closed) and viser's per-message task (the ``asyncio`` logger, "Task exception was never retrieved"; the
  message is dropped). ``MalformedMessageLog`` turns each into one line, at most one line per
  ``every_s`` for the whole server (a count of the lines held back rides on the next one), so a local
  client cannot flood the log. ``KINEDEPTH_VIZ_DEBUG=1`` keeps the full tracebacks. A frame over
  viser's 50 MiB limit is refused by websockets before it is read (close code 1009) and logs nothing.
- **Memory**: every connecting client is sent the whole scene (the robot meshes: ~10 MB with the
  visual meshes), serialised on viser's event-loop thread. When it leaves, viser's client tables are
  empty again, but part of the connection stays in reference cycles (its cancelled sender tasks, their
  frames and tracebacks, memoryviews of message arrays) until a full garbage collection, which Python
  seldom runs in a process of ~300k long-lived objects, and glibc keeps the blocks freed then in its
  heaps. Left alone, RSS grows by a quarter over 1000 connect/disconnect cycles and stays there, idle
  or not. ``MemoryTrim`` runs ``gc.collect()`` and ``malloc_trim(0)`` after a client leaves or once
  RSS has grown, at most every 5 s (a no-op where the C library has no ``malloc_trim``).
"""

from __future__ import annotations

import ctypes
import gc
import logging
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType

import viser

from ..core.errors import one_line

_VISER_DIR = str(Path(viser.__file__).resolve().parent)
LOGGERS = ("websockets.server", "asyncio")
"""The loggers through which viser's client-message failures reach the console."""


class MalformedMessageLog(logging.Filter):
    """A filter on ``LOGGERS``: viser's client-message failures become one rate-limited line each."""

    def __init__(self, *, every_s: float = 1.0, debug: bool | None = None) -> None:
        super().__init__()
        self.every_s = float(every_s)
        self.debug = bool(os.environ.get("KINEDEPTH_VIZ_DEBUG")) if debug is None else debug
        self.count = 0
        """Client-message failures seen (shown or held back)."""
        self.held_back = 0
        """Failures since the last line shown, not shown."""
        self._last: float | None = None
        self._lock = threading.Lock()

    def filter(self, record: logging.LogRecord) -> bool:
        exc = _client_failure(record)
        if exc is None:
            return True  # not ours: untouched
        with self._lock:
            self.count += 1
            if self.debug:
                return True
            now = time.monotonic()
            if self._last is not None and now - self._last < self.every_s:
                self.held_back += 1
                return False
            self._last, held, self.held_back = now, self.held_back, 0
        if record.name == "asyncio":
            line = f"client message ignored: {_describe(exc)}"
        else:
            line = f"client {_peer(record)}: connection closed after a bad message: {_describe(exc)}"
        if held:
            line += f" ({held} more since the last line, not shown)"
        record.msg, record.args = line, ()
        record.exc_info, record.exc_text, record.stack_info = None, None, None
        return True


def _client_failure(record: logging.LogRecord) -> BaseException | None:
    """The exception of a viser client-message failure logged in ``record``, else None."""
    if record.name not in LOGGERS or not record.exc_info or record.exc_info[1] is None:
        return None
    exc = record.exc_info[1]
    if record.name == "websockets.server":
        return exc if record.msg == "connection handler failed" else None
    return exc if _through_viser(record.exc_info[2]) else None


def _through_viser(tb: TracebackType | None) -> bool:
    while tb is not None:
        if tb.tb_frame.f_code.co_filename.startswith(_VISER_DIR):
            return True
        tb = tb.tb_next
    return False


def _describe(exc: BaseException) -> str:
    text = one_line(exc)
    name = type(exc).__name__
    return text if text == name else f"{name}: {text}"


def _peer(record: logging.LogRecord) -> str:
    try:
        host, port = record.websocket.remote_address[:2]  # set by websockets' LoggerAdapter
        return f"{host}:{port}"
    except Exception:  # noqa: BLE001 - a closed transport has no address
        return "?"


def rss_bytes() -> int | None:
    """This process's resident set size in bytes (None where ``/proc/self/statm`` is missing)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return None
    return pages * os.sysconf("SC_PAGE_SIZE")


def _malloc_trim() -> Callable[[int], int] | None:
    try:
        return getattr(ctypes.CDLL(None), "malloc_trim", None)
    except OSError:
        return None


class MemoryTrim:
    """Gives the memory clients left behind back to the OS: after a client leaves, or once RSS has grown.

    Checked every ``check_s`` seconds on its own thread (reading RSS costs microseconds); a pass runs
    when a client has left (``client_left``) or RSS is ``grow`` above its level after the last pass, at
    most every ``every_s`` seconds: a full ``gc.collect()`` (the connections' reference cycles; ~200 ms
    on this app's ~300k objects on a busy 2-core machine, holding the GIL), then ``malloc_trim(0)``
    (1-15 ms). An app that holds steady, with or without clients, never pays for a pass.
    """

    def __init__(self, *, check_s: float = 1.0, every_s: float = 5.0, grow: float = 0.05) -> None:
        self.check_s, self.every_s, self.grow = float(check_s), float(every_s), float(grow)
        self.passes = 0
        self._trim = _malloc_trim()
        self._level = rss_bytes()
        self._wanted = False
        self._last: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if self._trim is not None and self._level is not None:
            self._thread = threading.Thread(target=self._run, name="kinedepth-memory-trim", daemon=True)
            self._thread.start()

    def client_left(self, _client: object = None) -> None:
        """Ask for a pass at the next check (a viser ``on_client_disconnect`` callback)."""
        self._wanted = True

    def poll(self) -> bool:
        """Collect and trim now if a pass is due and the last one is ``every_s`` old; True if it ran."""
        rss = rss_bytes()
        if self._trim is None or rss is None or self._level is None:
            return False
        due = self._wanted or rss > self._level * (1 + self.grow)
        if not due or (self._last is not None and time.monotonic() - self._last < self.every_s):
            return False
        self._wanted = False
        gc.collect()
        self._trim(0)
        self._last = time.monotonic()
        self.passes += 1
        self._level = rss_bytes() or rss
        return True

    def _run(self) -> None:
        while not self._stop.wait(self.check_s):
            self.poll()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)


class ClientGuard:
    """``MalformedMessageLog`` on ``LOGGERS`` and a ``MemoryTrim`` told of each leaving client, for one server."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.log = MalformedMessageLog()
        for name in LOGGERS:
            logging.getLogger(name).addFilter(self.log)
        self.memory = MemoryTrim()
        server.on_client_disconnect(self.memory.client_left)

    def close(self) -> None:
        """Remove the filter and stop the trim thread (idempotent)."""
        for name in LOGGERS:
            logging.getLogger(name).removeFilter(self.log)
        self.memory.stop()
