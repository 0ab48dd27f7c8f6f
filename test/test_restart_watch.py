"""The lifecycle manager's restart decision (core/executive/lifecycle_manager.py), without
ROS: a restart is told by the process's identity (a new get_state server GID), however fast
it came back; a node whose process stays is left in the state someone put it in."""
from __future__ import annotations

from density_planner_ros.core.executive.lifecycle_manager import RestartWatch

OLD, NEW = "01" * 12, "02" * 12


def _watch() -> RestartWatch:
    watch = RestartWatch(["risk_estimator"])
    watch.brought_up("risk_estimator", True, [OLD])
    assert watch.observe("risk_estimator", "active", [OLD]) == ""
    return watch


def test_a_new_server_is_a_restart_even_when_no_check_went_unanswered():
    watch = _watch()
    # killed and back before a check: the old GID lingers (its lease), the new one appears
    why = watch.observe("risk_estimator", "unconfigured", [OLD, NEW])
    assert why.startswith("a new process") and NEW[:16] in why
    watch.brought_up("risk_estimator", True, [OLD, NEW])
    assert watch.observe("risk_estimator", "active", [OLD, NEW]) == ""
    assert watch.observe("risk_estimator", "active", [NEW]) == ""     # the old one expired


def test_a_restart_seen_while_the_node_does_not_answer_waits_for_its_answer():
    watch = _watch()
    assert watch.observe("risk_estimator", None, [OLD, NEW]) == ""
    assert watch.lost("risk_estimator")
    assert watch.observe("risk_estimator", "unconfigured", [NEW]).startswith("a new process")
    assert not watch.lost("risk_estimator")


def test_a_node_that_answers_again_after_silence_is_brought_up():
    watch = _watch()
    assert watch.observe("risk_estimator", None, []) == ""
    assert watch.observe("risk_estimator", "unconfigured", [OLD]) != ""


def test_a_deliberate_deactivate_or_cleanup_of_the_same_process_stays():
    watch = _watch()
    assert watch.observe("risk_estimator", "inactive", [OLD]) == ""
    assert watch.observe("risk_estimator", "unconfigured", [OLD]) == ""
    assert watch.observe("risk_estimator", "unconfigured", [OLD]) == ""


def test_without_server_identity_unconfigured_again_counts_as_a_restart():
    watch = RestartWatch(["risk_estimator"])
    watch.brought_up("risk_estimator", True, [])
    assert watch.observe("risk_estimator", "inactive", []) == ""
    assert watch.observe("risk_estimator", "unconfigured", []).startswith("unconfigured again")
    # a node whose bring-up failed is not retried on every check
    watch.brought_up("risk_estimator", False, [])
    assert watch.observe("risk_estimator", "unconfigured", []) == ""


def test_a_restart_during_a_failed_bring_up_is_brought_up_at_the_next_check():
    """Killed and started again while its activate was under way: the bring-up fails (the
    new process is unconfigured) and is recorded with the server it began with; the new
    server is a new process at the next check."""
    watch = RestartWatch(["risk_estimator"])
    watch.brought_up("risk_estimator", False, [OLD])
    assert watch.observe("risk_estimator", "unconfigured", [OLD, NEW]).startswith(
        "a new process")
