"""A long-lived process that holds one rclpy context, so a stand-in call needs no discovery.

Why: a new DDS participant takes 1-3 s on one machine before it has seen the graph
(announcements, the other participants' answers, then their endpoints), and ``import
rclpy`` costs another 0.3-0.5 s of CPU -- most of a stand-in's time, for a few milliseconds
of work. ``ros2 daemon`` solves the same problem for ros2cli; this is its counterpart for
the stand-ins, and it serves every verb (``topic echo`` and ``service call`` too, not only
the graph queries).

* The first stand-in call of an environment starts the daemon (``python -m
  density_planner_ros.cli daemon serve``, a session of its own, log next to its socket)
  and, as ros2cli does, runs itself in its own process meanwhile; every later call
  connects to the daemon's Unix socket, sends its argument list and prints what the daemon
  streams back. The daemon runs the same command in a thread of its
  own, on a fresh hidden node of the shared context (already discovered), with that
  thread's stdout and stderr routed to the caller.
* One daemon per environment: the socket's name is a hash of what changes the graph a
  process sees or the code it runs (ROS_DOMAIN_ID, the discovery range and peers, the RMW
  and its profile files, the interpreter, the package's location and its cli sources'
  modification times). A daemon is never shared between users (the directory is the
  user's own, mode 0700).
* It ends after :data:`IDLE_TIMEOUT` s without a request (``DENSITY_PLANNER_DAEMON_TIMEOUT``
  to change), on ``density-planner daemon stop``, or on SIGTERM. A call that finds no
  daemon, or one that ends before it took the request, runs in its own process as before
  (and starts a new daemon when none runs or starts: a daemon holds a lock file for its
  whole life, so two are never started for one environment);
  ``--no-daemon`` (or ``DENSITY_PLANNER_NO_DAEMON=1``) always does.
* Ctrl-C in the caller closes the connection: the daemon's command sees it as a shutdown
  (``Session.ok()`` false) and ends, exactly as in its own process.

The protocol: one JSON line from the caller (``{"argv": [...]}`` or ``{"op": "stop"}`` /
``{"op": "status"}``), then JSON lines from the daemon: ``{"ack": pid}`` once the command
was taken, ``{"o": text}`` / ``{"e": text}`` for stdout / stderr, ``{"x": status}`` at the
end. Nothing here imports rclpy: the caller's side must stay cheap.
"""
from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import signal
import socket
import stat
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import IO, Any, Callable, Iterator

#: A daemon without a request for this long [s] ends (``DENSITY_PLANNER_DAEMON_TIMEOUT``).
IDLE_TIMEOUT = 900.0
#: Longest ``daemon start`` waits for the daemon it started to listen [s].
START_TIMEOUT = 20.0
#: Environment variables that change the graph a participant sees or how it joins.
GRAPH_ENV = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS",
             "ROS_LOCALHOST_ONLY", "RMW_IMPLEMENTATION", "FASTRTPS_DEFAULT_PROFILES_FILE",
             "FASTDDS_DEFAULT_PROFILES_FILE", "ROS_DISCOVERY_SERVER", "CYCLONEDDS_URI",
             "ROS_SECURITY_ENABLE", "ROS_SECURITY_KEYSTORE", "ROS_SECURITY_ENCLAVE_OVERRIDE",
             "ROS_SECURITY_STRATEGY", "PYTHONPATH")
_CLI_DIR = Path(__file__).resolve().parents[1]


def disabled() -> bool:
    """``DENSITY_PLANNER_NO_DAEMON`` set to anything but ``0`` or empty."""
    return os.environ.get("DENSITY_PLANNER_NO_DAEMON", "0") not in ("", "0")


def idle_timeout() -> float:
    try:
        return max(1.0, float(os.environ.get("DENSITY_PLANNER_DAEMON_TIMEOUT", IDLE_TIMEOUT)))
    except ValueError:
        return IDLE_TIMEOUT


# ======================================================================= where it listens
def runtime_dir() -> Path:
    """The user's own directory for sockets and logs: ``DENSITY_PLANNER_DAEMON_DIR`` (a test
    run keeps its daemons apart so), else ``density_planner_ros-<uid>`` in
    ``$XDG_RUNTIME_DIR`` or the temporary directory; created mode 0700 and refused if
    someone else owns it."""
    own = os.environ.get("DENSITY_PLANNER_DAEMON_DIR")
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    path = Path(own) if own else Path(base) / f"density_planner_ros-{os.getuid()}"
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    info = path.lstat()
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid():
        raise OSError(f"{path} is not a directory of this user")
    return path


def environment_key(env: dict[str, str] | None = None) -> str:
    """Hash of everything that makes two calls need different daemons."""
    env = os.environ if env is None else env
    sources = sorted(_CLI_DIR.rglob("*.py"))
    parts = [sys.executable, str(_CLI_DIR)] + [f"{k}={env.get(k, '')}" for k in GRAPH_ENV]
    parts += [f"{p.name}:{p.stat().st_mtime_ns}" for p in sources]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def socket_path(env: dict[str, str] | None = None) -> Path:
    return runtime_dir() / f"graph-{environment_key(env)}.sock"


# ======================================================================= the caller's side
def _connect(path: Path) -> socket.socket | None:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.connect(str(path))
        return sock
    except OSError:
        sock.close()
        return None


def _daemon_alive(path: Path) -> bool:
    """A daemon (running or still starting) holds the lock file next to ``path`` from its
    first moment to its end."""
    with open(path.with_suffix(".lock"), "a") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(lock, fcntl.LOCK_UN)
        return False


def _start(path: Path, wait: bool) -> socket.socket | None:
    """Start a daemon for ``path`` unless one runs or starts already; with ``wait``,
    connect to it (None if it does not listen within :data:`START_TIMEOUT` s)."""
    if not _daemon_alive(path):
        with open(path.with_suffix(".log"), "w") as log:
            subprocess.Popen(
                [sys.executable, "-m", "density_planner_ros.cli", "daemon", "serve",
                 "--socket", str(path)],
                stdin=subprocess.DEVNULL, stdout=log, stderr=log, start_new_session=True)
    deadline = time.monotonic() + START_TIMEOUT
    while wait and time.monotonic() < deadline:
        sock = _connect(path)
        if sock is not None:
            return sock
        time.sleep(0.02)
    return None


def _line(frame: dict[str, Any]) -> bytes:
    """One frame of the protocol (module doc): a JSON object on a line of its own."""
    return (json.dumps(frame) + "\n").encode()


def _frames(sock: socket.socket) -> Iterator[dict[str, Any]]:
    with sock.makefile("r", encoding="utf-8") as reader:
        for line in reader:
            yield json.loads(line)


def _ask(sock: socket.socket, op: str) -> dict[str, Any] | None:
    """A daemon's answer to ``stop`` or ``status`` (None if it closed without one)."""
    with sock:
        sock.sendall(_line({"op": op}))
        return next(_frames(sock), None)


def _interruptible() -> None:
    """Let Ctrl-C end this call as it ends a ros2cli one (rclpy installs its own SIGINT
    handler whatever it inherited): SIGINT raises KeyboardInterrupt even when the process
    was started with it ignored or blocked, as a parent that ignores or blocks SIGINT
    passes on to its children."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def forward(argv: list[str]) -> int | None:
    """Run a stand-in's ``argv`` in the daemon and relay its output: the exit status, or
    None when no daemon took the command (then the caller runs it itself)."""
    _interruptible()
    try:
        path = socket_path()
        sock = _connect(path)
        if sock is None:            # this call runs itself; the daemon serves the next ones
            _start(path, wait=False)
            return None
    except OSError:
        return None
    with sock:
        taken = False
        try:
            sock.sendall(_line({"argv": argv}))
            for frame in _frames(sock):
                if "ack" in frame:
                    taken = True
                elif "o" in frame:
                    sys.stdout.write(frame["o"])
                    sys.stdout.flush()
                elif "e" in frame:
                    sys.stderr.write(frame["e"])
                    sys.stderr.flush()
                elif "x" in frame:
                    return int(frame["x"])
        except KeyboardInterrupt:       # as in its own process: Ctrl-C ends a call with 0
            return 0
        except (OSError, ValueError):
            pass
        if not taken:
            return None
        print("density-planner: error: the graph daemon ended before it answered (see "
              f"{path.with_suffix('.log')})", file=sys.stderr)
        return 1


def control(op: str, start: bool = False) -> dict[str, Any] | None:
    """``stop`` or ``status`` of this environment's daemon: its answer, None if none runs
    (``start``: start one first if none runs; None if it does not come up)."""
    path = socket_path()
    sock = _connect(path) or (_start(path, wait=True) if start else None)
    return None if sock is None else _ask(sock, op)


def stop_all() -> int:
    """Stop every daemon of :func:`runtime_dir` (whatever its environment); how many."""
    stopped = 0
    for path in runtime_dir().glob("graph-*.sock"):
        sock = _connect(path)
        stopped += sock is not None and _ask(sock, "stop") is not None
    return stopped


# ======================================================================= the daemon's side
class _Request(threading.local):
    """What the thread serving one caller writes to and whether that caller is gone."""
    sink: Callable[[str, str], None] | None = None
    gone: threading.Event | None = None


_REQUEST = _Request()
_SHARED: dict[str, Any] = {}          # "context": the rclpy context, "since": its start


def shared_context() -> tuple[Any, float] | None:
    """(context, monotonic start) in a daemon, None in a process of its own."""
    return (_SHARED["context"], _SHARED["since"]) if _SHARED else None


def caller_gone() -> bool:
    """True in a daemon thread whose caller closed the connection (Ctrl-C)."""
    return _REQUEST.gone is not None and _REQUEST.gone.is_set()


class _Router:
    """``sys.stdout``/``sys.stderr`` of the daemon: each thread's text goes to its caller
    (as frames of ``kind``), the daemon's own to its log."""

    def __init__(self, kind: str, log: IO[str]):
        self.kind, self.log = kind, log

    def write(self, text: str) -> int:
        if _REQUEST.sink is None:
            return self.log.write(text)
        _REQUEST.sink(self.kind, text)
        return len(text)

    def flush(self) -> None:
        if _REQUEST.sink is None:
            self.log.flush()

    def discard(self) -> None:
        """Drop this thread's further output (its caller closed the pipe)."""
        _REQUEST.sink = lambda _kind, _text: None

    def isatty(self) -> bool:
        return False


def _watch(conn: socket.socket, gone: threading.Event) -> None:
    """Set ``gone`` once the caller closes its end (it sends nothing after its request)."""
    try:
        conn.recv(1)
    except OSError:
        pass
    gone.set()


def _serve_one(conn: socket.socket, run: Callable[[list[str]], int],
               state: dict[str, Any]) -> None:
    """One caller: its request, the command's output as frames, its exit status."""
    lock = threading.Lock()

    def send(frame: dict[str, Any]) -> None:
        with lock:
            conn.sendall(_line(frame))

    with conn, conn.makefile("r", encoding="utf-8") as reader:
        try:
            request = json.loads(reader.readline() or "{}")
        except ValueError:
            return
        if request.get("op") in ("stop", "status"):
            send({"pid": os.getpid(), "since_s": round(time.monotonic() - _SHARED["since"], 1),
                  "served": state["served"], "socket": state["socket"]})
            if request["op"] == "stop":       # no new caller reaches this daemon from now on
                state["stop"] = True
                _unlink_if_ours(Path(state["socket"]), state["inode"])
            return
        argv = request.get("argv")
        if not isinstance(argv, list) or not all(isinstance(a, str) for a in argv):
            return
        gone = threading.Event()
        send({"ack": os.getpid()})
        threading.Thread(target=_watch, args=(conn, gone), daemon=True).start()
        _REQUEST.sink = lambda kind, text: send({kind: text})
        _REQUEST.gone = gone
        try:
            code = run(argv)
        except SystemExit as exc:         # argparse (the caller parsed the same argv first)
            code = exc.code if isinstance(exc.code, int) else 2
        except BaseException as exc:      # never the daemon's end: one line for the caller
            print(f"density-planner: error: {type(exc).__name__}: {exc}", file=sys.stderr)
            code = 1
        _REQUEST.sink, _REQUEST.gone = None, None
        try:
            send({"x": int(code or 0)})
        except OSError:                   # the caller is gone
            pass


def serve(path: Path, run: Callable[[list[str]], int], idle: float) -> int:
    """Listen on ``path`` until :func:`idle_timeout` passes without a caller, a ``stop``
    request or SIGTERM; every caller is served in a thread of its own by ``run(argv)``."""
    lock = open(path.with_suffix(".lock"), "a")     # held to the end (_daemon_alive)
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:                          # another one was started at once
        return 0
    # local: rclpy (the callers' side of this module must not load it)
    import rclpy
    context = rclpy.Context()
    rclpy.init(args=["density-planner-daemon"], context=context)
    # a node that lives as long as the context: when the last node of a context is
    # destroyed, rmw_fastrtps forgets the other participants' nodes (every later node of
    # the context then sees only itself)
    anchor = rclpy.create_node(f"_density_planner_daemon_{os.getpid()}", context=context,
                               start_parameter_services=False)
    _SHARED.update(context=context, since=time.monotonic())
    log = sys.stdout
    sys.stdout, sys.stderr = _Router("o", log), _Router("e", log)
    state: dict[str, Any] = {"served": 0, "stop": False, "socket": str(path)}
    signal.signal(signal.SIGTERM, lambda *_: state.update(stop=True))
    listener, state["inode"] = _listen(path)
    last = time.monotonic()
    busy: list[threading.Thread] = []
    try:
        while not state["stop"] and context.ok():
            busy = [t for t in busy if t.is_alive()]
            if busy:
                last = time.monotonic()
            elif time.monotonic() - last > idle:
                break
            try:
                conn, _ = listener.accept()
            except socket.timeout:
                continue
            if state["stop"]:                 # taken after a stop: the caller runs it itself
                conn.close()
                break
            state["served"] += 1
            t = threading.Thread(target=_serve_one, args=(conn, run, state), daemon=True)
            t.start()
            busy.append(t)
    finally:
        _unlink_if_ours(path, state["inode"])
        listener.close()
        for t in busy:                        # the calls under way end first (bounded)
            t.join(timeout=5.0)
        anchor.destroy_node()
        context.try_shutdown()
    return 0


def _listen(path: Path) -> tuple[socket.socket, int]:
    """Bind under a temporary name and rename into place: a caller never connects to a
    socket that is not listening yet, and a stale file of a dead daemon is replaced."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass
    listener.bind(str(tmp))
    listener.listen(16)
    listener.settimeout(0.5)
    inode = os.stat(tmp).st_ino
    os.replace(tmp, path)
    return listener, inode


def _unlink_if_ours(path: Path, inode: int) -> None:
    """Remove the socket file unless a newer daemon has already put its own there."""
    try:
        if os.stat(path).st_ino == inode:
            os.unlink(path)
    except OSError as exc:
        if exc.errno != errno.ENOENT:
            raise
