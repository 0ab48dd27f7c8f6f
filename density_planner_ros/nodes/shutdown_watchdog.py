"""A node process ends after SIGINT/SIGTERM, whatever its middleware does on the way out.

A node asked to stop has done its work once its spin has ended; what is left is tearing
down its interfaces, the node and its DDS participant. Now and then that teardown does
not return (a participant's deletion waiting on a thread of its own is a known class of
DDS hang), and a process that outlives SIGINT and SIGTERM is killed with SIGKILL by
whatever supervises it -- ``ros2 launch``, a test, systemd -- after its grace period, with
nothing said about where it stood.

:meth:`ShutdownWatchdog.arm`, called when the spin has ended, starts a daemon thread: a
process still running ``seconds`` later writes every thread's stack to stderr (the node's
log) with one line saying why, and exits with the node's exit code: before its
supervisors' SIGKILL (``ros2 launch`` escalates to SIGTERM after 5 s and SIGKILL after
10 s), so the log says where the teardown stood. A normal teardown takes well under a
second. Nothing runs before the spin ends (a running node has no extra thread); a
callback blocked in Python when SIGINT arrives ends on the KeyboardInterrupt rclpy
raises in it, so the spin ends too.
"""
from __future__ import annotations

import faulthandler
import os
import sys
import threading
import time

#: how long a teardown may take before the process ends on its own [s]
SHUTDOWN_GRACE_S = 5.0


class ShutdownWatchdog:
    """Ends the process ``seconds`` after :meth:`arm`, unless it ended first."""

    def __init__(self, name: str, seconds: float = SHUTDOWN_GRACE_S):
        self.name = name
        self.seconds = seconds
        self._armed = False

    def arm(self, code: int) -> None:
        """Start the grace period now (once); ``code``: the exit code to end with."""
        if self._armed:
            return
        self._armed = True
        threading.Thread(target=self._expire, args=(code,), name="shutdown_watchdog",
                         daemon=True).start()

    def _expire(self, code: int) -> None:
        time.sleep(self.seconds)
        try:
            sys.stdout.flush()
            sys.stderr.write(f"[{self.name}] shutdown did not finish within "
                             f"{self.seconds:g} s of the end of its spin; every thread's "
                             f"stack follows, then the process exits with {code}\n")
            faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
            sys.stderr.flush()
        finally:
            os._exit(code)
