"""The run's ROS domain pool (test/ros_domains.py): a domain is lent only when nothing is
bound to its DDSI ports and no other pool holds it, and a real rclpy participant makes its
domain busy. The ports are bound here by plain UDP sockets (what a participant binds) on
domains the run's own pool holds meanwhile."""
from __future__ import annotations

import socket
import time
from typing import Iterator

import pytest

from ros_domains import (PORT_BASE, DomainPool, bound_udp_ports, candidates_from_env,
                         domain_in_use, domain_ports, ephemeral_ports)


def _bind(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("0.0.0.0", port))
    return s


@pytest.fixture
def spare(ros_domains) -> Iterator[list[int]]:
    """Three domains free now, held by the run's pool for the test (so nothing else of this
    run or another one starts there); the test's own pools lock in ``tmp_path``."""
    held = [ros_domains.take() for _ in range(3)]
    try:
        yield sorted(held)
    finally:
        for d in held:
            ros_domains.give_back(d)


def test_the_port_mapping_is_the_ddsi_one():
    # domain 0, participant 0: discovery 7410, user data 7411; domain 1: 250 higher
    assert {7400, 7401, 7410, 7411, 7412, 7413} <= domain_ports(0)
    assert min(domain_ports(1)) == PORT_BASE + 250 and max(domain_ports(232)) < 65536


def test_a_bound_participant_port_makes_the_domain_busy_and_the_pool_skips_it(spare, tmp_path):
    busy, free = spare[0], spare[1]
    # participant index 3's user-data port: a domain whose first participants have left
    sock = _bind(PORT_BASE + 250 * busy + 11 + 2 * 3)
    try:
        assert domain_in_use(busy) and not domain_in_use(free)
        assert sock.getsockname()[1] in bound_udp_ports()
        pool = DomainPool([busy, free], lock_dir=tmp_path)
        assert pool.take() == free
        with pytest.raises(RuntimeError, match="no free ROS domain"):
            pool.take()                  # busy is bound, free is lent
        pool.give_back(free)
    finally:
        sock.close()
    assert not domain_in_use(busy)


def test_two_pools_never_lend_the_same_domain_and_a_returned_one_goes_last(spare, tmp_path):
    a, b = DomainPool(spare, lock_dir=tmp_path), DomainPool(spare, lock_dir=tmp_path)
    got = [a.take(), b.take(), a.take()]
    assert sorted(got) == spare                       # three different domains
    with pytest.raises(RuntimeError):
        b.take()
    a.give_back(got[0])
    assert b.take() == got[0]
    b.close()
    a.close()
    pool = DomainPool(spare, lock_dir=tmp_path)
    first = pool.take()
    pool.give_back(first)
    assert pool.take() != first                       # the next in line, not the same one
    pool.close()


def test_the_callers_own_domain_is_never_lent():
    assert candidates_from_env({"DENSITY_TEST_DOMAINS": "150-153", "ROS_DOMAIN_ID": "151"}) \
        == [150, 152, 153]
    whole = candidates_from_env({})
    assert sorted(whole) == list(range(101, 233))     # above the demo's 1 + pid % 100
    # first the domains no ephemeral socket can disturb
    ephemeral = ephemeral_ports()
    outside = [d for d in whole if not any(p in ephemeral for p in domain_ports(d))]
    assert outside and whole[:len(outside)] == outside


def test_a_running_rclpy_participant_makes_its_domain_busy(spare):
    pytest.importorskip("rclpy")
    from ros_probe import Probe
    domain = spare[2]
    assert not domain_in_use(domain)
    probe = Probe(domain, "domain_pool_probe")
    try:
        deadline = time.monotonic() + 10.0
        while not domain_in_use(domain) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert domain_in_use(domain)
    finally:
        probe.close()
