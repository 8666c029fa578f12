"""Nothing hangs (issue 20): a drive that fails stops seo-eval within seconds with its error, on every
backend; a drive that hangs stops it after its timeout. Each case runs in a subprocess with a timeout, so
that a regression fails the test instead of hanging it.

The regression: `seo-eval --obstacles 3 --runs 1 --out d` (no straight_3.yaml) waited forever — the
worker's ConfigError could not be unpickled by multiprocessing (its __init__ takes four arguments), the
pool's result thread died and imap never returned."""

from __future__ import annotations

import pickle
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from seod.config import ConfigError

pytestmark = pytest.mark.integration

PRELUDE = """
import sys, time
from seod_experiments import executors
from seod_experiments.grid import EvaluationGrid
from seod_experiments.runs import run_grid
from seod.config import load_config

def report(fn):
    start = time.monotonic()
    try:
        fn()
    except executors.TaskFailed as exc:
        kind = "timeout" if isinstance(exc, executors.TaskTimedOut) else "failed"
        print(f"{kind} usage={exc.usage} type={exc.error_type} after={time.monotonic() - start:.1f}: {exc}")
        return
    print("no error")
"""


def run_script(body: str, timeout_s: float = 180.0) -> str:
    """Run PRELUDE + body in a fresh interpreter; its stdout. A hang is a test failure, not a hung test."""
    script = PRELUDE + textwrap.dedent(body)
    try:
        done = subprocess.run(
            [sys.executable, "-c", script], capture_output=True, text=True, timeout=timeout_s, check=False
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"hung for {timeout_s:g} s")
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


def test_config_error_pickles_with_its_fields() -> None:
    error = ConfigError("site.yaml", "runtime.tau_ms", "a number > 0", -20)
    again = pickle.loads(pickle.dumps(error))
    assert type(again) is ConfigError and str(again) == str(error)
    assert (again.file, again.key, again.expected) == ("site.yaml", "runtime.tau_ms", "a number > 0")


@pytest.mark.parametrize("backend", ["serial", "process"])
def test_a_drive_that_fails_in_a_worker_stops_the_run_with_its_error(backend: str) -> None:
    """The hang of issue 20, below the CLI (whose pre-check now refuses --obstacles 3 before any drive)."""
    mapper = "executors.serial_map" if backend == "serial" else "executors.process_map(2)"
    out = run_script(f"""
        protocol = EvaluationGrid(taus_ms=[20.0], controls=["filtered"], obstacles=[0, 3], methods=["gating"],
                               expirations=["path"], runs=2)
        report(lambda: run_grid(protocol, load_config(), {mapper}))
    """)
    assert out.startswith("failed usage=True type=ConfigError"), out
    assert "3 obstacles" in out and "straight_3.yaml" in out
    assert float(out.split("after=")[1].split(":")[0]) < 60


def test_an_exception_that_cannot_cross_a_process_boundary_still_stops_the_run() -> None:
    out = run_script("""
        class Unpicklable(Exception):
            def __init__(self, a, b):
                super().__init__(f"{a}/{b}")

        def job(x):
            if x == 3:
                raise Unpicklable(1, 2)
            time.sleep(0.05)
            return x

        report(lambda: list(executors.process_map(2)(executors.Guarded(job, 10.0), list(range(20)))))
    """)
    assert out.startswith("failed usage=False type=Unpicklable"), out
    # What multiprocessing would have had to do without Guarded — checked in a fresh interpreter, since
    # a library loaded earlier in this one (tblib, through distributed) may have made exceptions picklable.
    check = (
        "import pickle\n"
        "class U(Exception):\n"
        "    def __init__(self, a, b):\n"
        "        super().__init__(f'{a}/{b}')\n"
        "try:\n"
        "    pickle.loads(pickle.dumps(U(1, 2)))\n"
        "except TypeError:\n"
        "    raise SystemExit(0)\n"
        "raise SystemExit(1)\n"
    )
    assert subprocess.run([sys.executable, "-c", check], timeout=60).returncode == 0


@pytest.mark.parametrize("backend", ["serial", "process"])
def test_a_drive_past_its_timeout_stops_the_run(backend: str) -> None:
    mapper = "executors.serial_map" if backend == "serial" else "executors.process_map(2)"
    out = run_script(f"""
        def job(x):
            time.sleep(60 if x == 1 else 0.01)
            return x

        report(lambda: list({mapper}(executors.Guarded(job, 1.0), [0, 1, 2])))
    """)
    assert out.startswith("timeout usage=False type=timeout"), out
    assert float(out.split("after=")[1].split(":")[0]) < 20


def test_a_worker_that_never_answers_is_caught_by_the_watchdog() -> None:
    """A job stuck where no signal reaches it (no timeout of its own here, a killed worker): the parent
    stops waiting after watchdog_s and kills the pool."""
    out = run_script("""
        import os, signal

        def job(x):
            if x == 2:
                os.kill(os.getpid(), signal.SIGKILL)  # the OOM killer, say
            return x

        report(lambda: list(executors.process_map(2, watchdog_s=3.0)(executors.Guarded(job, None), [0, 1, 2, 3])))
    """)
    assert out.startswith("timeout usage=False"), out
    assert float(out.split("after=")[1].split(":")[0]) < 20


def test_a_failing_drive_on_dask_stops_the_run() -> None:
    pytest.importorskip("distributed")
    out = run_script(
        """
        from distributed import LocalCluster

        protocol = EvaluationGrid(taus_ms=[20.0], controls=["filtered"], obstacles=[3], methods=["gating"],
                               expirations=["path"], runs=1)
        with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=None) as cluster:
            report(lambda: run_grid(protocol, load_config(), executors.dask_map(cluster.scheduler_address)))
        """,
        timeout_s=300.0,
    )
    assert "failed usage=True type=ConfigError" in out and "straight_3.yaml" in out, out


def test_an_unreachable_dask_scheduler_is_refused_in_seconds() -> None:
    out = run_script("""
        import distributed  # imported first: the bound is on the connection, not on importing Dask

        def run():
            try:
                executors.connect("tcp://127.0.0.1:9", timeout_s=2.0)
            except executors.BackendUnavailable as exc:
                print(f"unavailable after={time.monotonic() - start:.1f}: {exc}")
        start = time.monotonic()
        run()
    """)
    assert out.startswith("unavailable"), out
    assert float(out.split("after=")[1].split(":")[0]) < 10


def test_seo_eval_refuses_an_obstacle_count_without_a_scenario_before_any_drive(tmp_path: Path) -> None:
    start = time.monotonic()
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "seod_tools.eval",
            "--obstacles",
            "3",
            "--runs",
            "1",
            "--out",
            str(tmp_path / "d"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 2, done.stderr
    assert "argument --obstacles: no scenario for 3 obstacles" in done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "d").exists()
    assert time.monotonic() - start < 60
