"""Tests of the executor seam (``eval.parallel``): the standard-library pool and Dask give the same JSON.

The benchmark runs 2 small trajectories on the default pool (in this process, then a 2-process spawn
pool) and on a real 2-worker Dask ``LocalCluster``; the JSON must be identical except for what
measures the run itself (wall time, ms/frame, the machine). A scheduler address that nothing answers
ends with a ``ConnectionError`` naming it; a missing ``distributed`` with one line naming the extra.
"""

from __future__ import annotations

import socket
import sys

import pytest

from kinedepth_viz.cli.main import run as cli_run
from kinedepth_viz.eval.benchmark import run_benchmark
from kinedepth_viz.eval.parallel import Executor, map_tasks, open_pool

SMALL = dict(trajectories=2, seed=5, frames=2, width=96, height=72)
METHODS = ["kf", "lstm", "kf_disparity_slow"]


def _stable(d: dict) -> dict:
    """The benchmark JSON without what measures the run: wall time, ms/frame, the machine, the workers."""
    d = {k: v for k, v in d.items() if k not in ("wall_s", "machine")}
    d["config"] = {k: v for k, v in d["config"].items() if k != "workers"}
    d["methods"] = {m: {k: v for k, v in row.items() if k != "ms_per_frame"} for m, row in d["methods"].items()}
    return d


def _square(x: int) -> int:
    return x * x


def _free_port() -> int:
    """A port in this suite's range (8500-8599) that nothing listens on."""
    for port in range(8599, 8499, -1):
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    pytest.skip("no free port in 8500-8599")


def test_executor_parse() -> None:
    assert Executor.parse(None) == Executor() == Executor.parse("process")
    assert Executor.parse("dask").kind == "dask"
    e = Executor.parse("tcp://10.0.0.5:8786")
    assert (e.kind, e.address, str(e)) == ("scheduler", "tcp://10.0.0.5:8786", "tcp://10.0.0.5:8786")
    for bad in ("threads", "tcp://host", "tcp://:8786", "tcp://h:0", "tcp://h:99999", "tcp://h:x"):
        with pytest.raises(ValueError, match="expected"):
            Executor.parse(bad)


@pytest.fixture(scope="module")
def dask_pool():
    """One 2-worker ``LocalCluster`` for the tests of this module (it takes seconds to start)."""
    with open_pool("dask", workers=2) as pool:
        yield pool


def test_benchmark_json_identical_on_every_executor(dask_pool) -> None:
    # the spawn pool against workers=1: tests/eval/test_benchmark.py
    one = run_benchmark(METHODS, workers=1, **SMALL).to_json()
    dask = run_benchmark(METHODS, workers=2, executor=dask_pool, **SMALL).to_json()
    assert _stable(dask) == _stable(one)
    # not vacuous: the methods differ from each other, and every trajectory was scored
    errs = [one["methods"][m]["scene_error_m"] for m in METHODS]
    assert all(e is not None and e > 0 for e in errs) and len(set(errs)) == len(errs)


def test_open_pool_keeps_order_over_several_maps(dask_pool) -> None:
    assert dask_pool.workers == 2
    assert dask_pool.map(_square, list(range(7))) == [k * k for k in range(7)]
    assert map_tasks(_square, [3, 1], executor=dask_pool) == [9, 1]


def test_scheduler_that_does_not_answer() -> None:
    port = _free_port()
    with pytest.raises(ConnectionError, match=rf"tcp://127.0.0.1:{port}: no Dask scheduler answered within 1 s"):
        with open_pool(f"tcp://127.0.0.1:{port}", connect_timeout_s=1.0):
            pass


def test_cli_scheduler_that_does_not_answer(tmp_path, capsys) -> None:
    port = _free_port()
    argv = ["benchmark", "--out", str(tmp_path / "b"), "--trajectories", "1", "--frames", "2"]
    code = cli_run([*argv, "--method", "kf", "--executor", f"tcp://127.0.0.1:{port}", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1
    assert (
        err[0]
        == f"kinedepth-viz: error: --executor tcp://127.0.0.1:{port}: no Dask scheduler answered within 10 s (OSError)"
    )


def test_cli_bad_executor(tmp_path, capsys) -> None:
    code = cli_run(["pick-place", "--json", str(tmp_path / "p.json"), "--executor", "threads"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("kinedepth-viz: error: --executor: expected 'process'")


def test_missing_dask_names_the_extra(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(ImportError, match=r"needs the 'dask' extra: pip install 'kinedepth-viz\[dask\]'"):
        map_tasks(_square, [1, 2], workers=2, executor="dask")
