"""The suite's scheduler (test/xdist_groups.py), driven as pytest-xdist drives it: two
workers that run what they are sent, in order, holding each batch's last test back until
more arrives or they are shut down (as xdist's worker does, for fixture teardown). Every
file runs on one worker, every closed-loop file on the same one, the closed loop and the
longest files are handed out first, and every test runs exactly once."""
from __future__ import annotations

import itertools
from types import SimpleNamespace

import pytest

pytest.importorskip("xdist")

from xdist_groups import (CLOSED_LOOP, LONGEST_FIRST, FileGroupScheduling,  # noqa: E402
                          xdist_group)

#: the order in which units of work are sent, over both workers
SENDS = itertools.count()


class Worker:
    """What the scheduler sees of an xdist worker: it is sent indices into the collection
    and may be shut down; :meth:`step` runs its next test if it may."""

    def __init__(self, name: str):
        self.name, self.queue, self.ran, self.shutting_down = name, [], [], False
        self.gateway = SimpleNamespace(id=name)
        self.batches: list[list[int]] = []
        self.sent_at: list[int] = []

    def send_runtest_some(self, indices: list[int]) -> None:
        self.queue.extend(indices)
        self.batches.append(list(indices))
        self.sent_at.append(next(SENDS))

    def shutdown(self) -> None:
        self.shutting_down = True

    def step(self) -> bool:
        """Run the next test (its index is then ``ran[-1]``), unless it is held back."""
        if len(self.queue) > 1 or (self.queue and self.shutting_down):
            self.ran.append(self.queue.pop(0))
            return True
        return False


COLLECTION = (
    [f"test/integration/{name}::test_{i}" for name in sorted(CLOSED_LOOP) for i in range(2)]
    + [f"test/integration/test_lifecycle.py::test_{i}" for i in range(3)]
    + [f"test/test_bag_io.py::test_{i}" for i in range(4)]
    + [f"{path}::test_{i}" for path in LONGEST_FIRST[:3] for i in range(2)]
    + ["test/test_zz_last.py::test_only"])


def _run(collection: list[str]) -> tuple[dict[str, list[str]], list[str]]:
    """{worker: the tests it ran, in order}, and the units in the order they were sent."""
    config = SimpleNamespace(getvalue=lambda name: ["popen", "popen"] if name == "tx" else None,
                             option=SimpleNamespace(loadscopereorder=False))
    sched = FileGroupScheduling(config)
    workers = [Worker("gw0"), Worker("gw1")]
    for w in workers:
        sched.add_node(w)
        sched.add_node_collection(w, collection)
    sched.schedule()
    for _ in range(10 * len(collection)):
        progressed = False
        for w in workers:
            if w.step():
                progressed = True
                sched.mark_test_complete(w, w.ran[-1])
        if not progressed:
            break
    ran = {w.name: [collection[i] for i in w.ran] for w in workers}
    sends = sorted((at, xdist_group(collection[batch[0]]))
                   for w in workers for at, batch in zip(w.sent_at, w.batches))
    return ran, [group for _, group in sends]


def test_each_file_on_one_worker_the_closed_loop_on_one_and_the_longest_first():
    ran, sent = _run(COLLECTION)
    assert sorted(ran["gw0"] + ran["gw1"]) == sorted(COLLECTION)     # each test once
    worker_of = {t.split("::")[0]: w for w, tests in ran.items() for t in tests}
    for w, tests in ran.items():
        assert all(worker_of[t.split("::")[0]] == w for t in tests)
    closed = {w for f, w in worker_of.items() if f.rsplit("/", 1)[-1] in CLOSED_LOOP}
    assert len(closed) == 1                              # never two closed loops at once
    # handed out: the closed loop, the longest files in their order, then the rest in
    # collection order
    files = list(dict.fromkeys(t.split("::")[0] for t in COLLECTION))
    rest = [f for f in files if f.rsplit("/", 1)[-1] not in CLOSED_LOOP
            and f not in LONGEST_FIRST]
    assert sent == ["closed_loop", *LONGEST_FIRST[:3], *rest]
