"""Shared fixtures: keep small and general."""

from __future__ import annotations

import functools
import os
from pathlib import Path
import re
import shutil
from typing import Iterator

import pytest

from exo_rt.can.netns import NetnsSession


@pytest.fixture
def netns_session() -> Iterator[NetnsSession]:
    """A private network namespace with loopback multicast; every child dies at teardown."""
    if shutil.which("unshare") is None:
        pytest.fail("unshare (util-linux) is missing; run scripts/bootstrap")
    session = NetnsSession()
    try:
        yield session
    finally:
        session.close()


# With pytest-xdist (`scripts/run-tests` uses `-n 2 --dist loadgroup`), every test that starts
# processes, real-time loops, Ray, Zenoh or timed threads runs in one group, i.e. one after the
# other on one worker: two SCHED_FIFO benches at once would share the 2 cores and miss their
# deadlines. In-process computations run beside them on the other worker, a module at a time (its
# module-scoped fixtures, often simulations, are then computed once).
_PROCESS_WORDS = re.compile(
    r"subprocess|spawn|netns|Popen|multiprocessing|import ray|ray\.|zenoh|sched_|SCHED|CycleClock|"
    r"time\.sleep|threading|ProcessPool|another process")


@functools.lru_cache(maxsize=None)
def _starts_processes(path: str) -> bool:
    return bool(_PROCESS_WORDS.search(Path(path).read_text()))


def _untimed(item: pytest.Item) -> bool:
    return item.get_closest_marker("untimed") is not None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if _starts_processes(str(item.path)):
            # Processes whose timing no assertion reads (pip, Ray trials, process pools, forked
            # config checks) run beside the timed group, a module at a time, at nice 19.
            group = item.path.stem if _untimed(item) else "processes"
            item.add_marker(pytest.mark.xdist_group(group))
            # One rerun for a test of real processes on a shared 2-core VM: a deschedule of
            # 100 ms can miss a window there. A rerun is reported (`R` in the summary, -ra);
            # a test that fails twice fails the suite.
            item.add_marker(pytest.mark.flaky(reruns=1))
        else:
            item.add_marker(pytest.mark.xdist_group(item.path.stem))


@pytest.fixture(autouse=True)
def _in_process_tests_yield_the_cpu(request: pytest.FixtureRequest) -> Iterator[None]:
    """Beside a timed process test on the other worker, an in-process test runs at nice 19, so it
    only takes the CPU the processes leave idle (a real-time walk mostly waits), and so does an
    untimed process test (Ray and process pools start many threads: at nice 10 together they
    outweighed a process of the timed group); a timed one at 0. Only as root (lowering the nice
    value back needs it) and only under xdist."""
    if "PYTEST_XDIST_WORKER" in os.environ and os.geteuid() == 0:
        timed = _starts_processes(str(request.node.path)) and not _untimed(request.node)
        nice = 0 if timed else 19
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    yield
