"""ROS domain ids for a test run, each one checked free before it is handed out.

Why: tests on fixed domains were answered by other processes on the same machine (a
``density-planner demo``, a second run of the suite). Every test that talks DDS takes its
domain from one :class:`DomainPool` (the ``ros_domains`` fixture of test/conftest.py), which
hands out a domain only when

1. **no participant is bound to it**: every DDS implementation that follows the DDSI-RTPS
   port mapping (Fast DDS, which the rclpy wheels use, Cyclone DDS, Connext) binds, for a
   participant of index ``i`` on domain ``d``, the UDP ports ``7410 + 250 d + 2 i``
   (discovery) and ``7411 + 250 d + 2 i`` (user data), and ``7400 + 250 d`` / ``7401 + 250 d``
   when it listens on multicast. A participant takes the lowest free index, so a domain in
   use has one of its first indices bound. The pool reads the bound ports from
   ``/proc/net/udp`` and ``/proc/net/udp6``: it sees every process of the machine's
   network namespace at once, creates no participant of its own (a probing rclpy node would
   itself occupy the domain and need seconds of discovery per candidate) and costs a
   millisecond, so it is repeated for every test, not once per run;
2. **no other run holds it**: the pool holds an exclusive ``flock`` on
   ``$TMPDIR/density_planner_ros-domains/<d>.lock`` for as long as the domain is lent, so two
   suites (or two pytest-xdist workers) started together never pick the same one, and a
   crashed run's locks go with its process.

The candidates are 101..232 (``DENSITY_TEST_DOMAINS="lo-hi"`` to change): the demo picks
``1 + pid % 100`` when ``ROS_DOMAIN_ID`` is unset or above 101 (graph/processes.py
``default_domain_id``), so a demo started *after* a domain was lent cannot land on it; the
caller's own ``ROS_DOMAIN_ID`` (where their other tools run) is never lent. 232 is the
largest id whose ports fit below 65536; the ids whose ports lie above the kernel's ephemeral
range (215..232 on a default Linux) are lent first. A domain given back goes to the end of the line, so
the processes of one test have left it long before it is lent again.
"""
from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator, Sequence

#: DDSI-RTPS port mapping (the specification's defaults, which Fast DDS uses)
PORT_BASE, DOMAIN_GAIN, PARTICIPANT_GAIN = 7400, 250, 2
DISCOVERY_UNICAST, USER_UNICAST, USER_MULTICAST = 10, 11, 1
#: participant indices looked at per domain (a domain in use has one of its first ones)
INDICES = 10
DEFAULT_RANGE = (101, 232)


def domain_ports(domain: int, indices: int = INDICES) -> set[int]:
    """The UDP ports a participant on ``domain`` binds (multicast and the first unicast)."""
    base = PORT_BASE + DOMAIN_GAIN * domain
    ports = {base, base + USER_MULTICAST}
    for i in range(indices):
        ports.add(base + DISCOVERY_UNICAST + PARTICIPANT_GAIN * i)
        ports.add(base + USER_UNICAST + PARTICIPANT_GAIN * i)
    return ports


def bound_udp_ports() -> set[int]:
    """Every local UDP port bound on this machine (IPv4 and IPv6), from /proc/net."""
    ports: set[int] = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        with contextlib.suppress(FileNotFoundError):
            for line in Path(table).read_text().splitlines()[1:]:
                local = line.split()[1]                 # "0100007F:1CE8" (hex ip:port)
                ports.add(int(local.rsplit(":", 1)[1], 16))
    return ports


def domain_in_use(domain: int, bound: set[int] | None = None) -> bool:
    """True when a DDS participant (of any process on this machine) is on ``domain``."""
    return bool(domain_ports(domain) & (bound_udp_ports() if bound is None else bound))


def ephemeral_ports() -> range:
    """The ports the kernel hands out to sockets bound to port 0 (every DDS participant
    opens some): a participant's fixed port in this range may be taken by chance."""
    try:
        lo, hi = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
    except (FileNotFoundError, ValueError):
        lo, hi = 32768, 60999                      # the Linux default
    return range(int(lo), int(hi) + 1)


def candidates_from_env(environ=os.environ) -> list[int]:
    """101..232, or ``DENSITY_TEST_DOMAINS="lo-hi"``; never the caller's ROS_DOMAIN_ID.
    Domains whose ports lie outside the ephemeral range come first (215..232 on a default
    Linux), so that no socket of another process can take a participant's port."""
    spec = environ.get("DENSITY_TEST_DOMAINS", "")
    lo, hi = (int(v) for v in spec.split("-")) if spec else DEFAULT_RANGE
    own = environ.get("ROS_DOMAIN_ID", "")
    ephemeral = ephemeral_ports()
    domains = [d for d in range(lo, hi + 1) if str(d) != own]
    return sorted(domains, key=lambda d: any(p in ephemeral for p in domain_ports(d)))


class DomainPool:
    """Lends domain ids that no participant uses and no other run holds (module doc)."""

    def __init__(self, candidates: Sequence[int], lock_dir: Path | None = None):
        if not candidates:
            raise ValueError("no candidate ROS domain ids")
        self.queue = list(candidates)
        self.lock_dir = lock_dir or Path(tempfile.gettempdir()) / "density_planner_ros-domains"
        self.lock_dir.mkdir(parents=True, exist_ok=True)
        self.lent: dict[int, IO[bytes]] = {}

    def take(self) -> int:
        """The first free candidate in line, locked until :meth:`give_back`."""
        bound = bound_udp_ports()
        for _ in range(len(self.queue)):
            domain = self.queue.pop(0)
            self.queue.append(domain)
            if domain_in_use(domain, bound):
                continue
            fh = open(self.lock_dir / f"{domain}.lock", "wb")
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                fh.close()                              # another run holds it
                continue
            self.lent[domain] = fh
            return domain
        raise RuntimeError(f"no free ROS domain among {len(self.queue)} candidates "
                           f"{min(self.queue)}..{max(self.queue)} ({len(self.lent)} lent "
                           "by this run): set DENSITY_TEST_DOMAINS=lo-hi")

    def give_back(self, domain: int) -> None:
        fh = self.lent.pop(domain)
        fcntl.flock(fh, fcntl.LOCK_UN)
        fh.close()

    @contextlib.contextmanager
    def lease(self) -> Iterator[int]:
        """A domain for the ``with`` block."""
        domain = self.take()
        try:
            yield domain
        finally:
            self.give_back(domain)

    def close(self) -> None:
        for domain in list(self.lent):
            self.give_back(domain)
