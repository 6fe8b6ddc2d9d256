"""``swarm land``'s decisions (:class:`swarm_service.ops.land.Landing`) on a fake clock."""

from swarm_service.ops.land import Landing


def plan(targets=("f1", "f2", "leader"), discover_s=3.0):
    return Landing(list(targets), "leader", 0.0, discover_s)


def test_every_target_that_is_up_is_sent_at_once_followers_before_the_leader():
    p = plan()
    send, lines = p.step(0.1, alive={"f1", "f2", "leader"}, listening=())
    assert send == ["f1", "f2", "leader"]
    assert lines == ["f1: land sent", "f2: land sent", "leader: land sent"]


def test_a_command_subscriber_alone_counts_as_reached():
    p = plan(("f1",))
    assert p.step(0.1, alive=(), listening={"f1"})[0] == ["f1"]


def test_liveliness_seen_once_counts_even_when_it_is_gone_at_send_time():
    p = plan(("f1",))
    p.seen.add("f1")  # seen by an earlier step
    send, lines = p.step(0.2, alive=(), listening=())
    assert send == ["f1"]
    assert "f1: landed and ended after 0.0 s" in lines
    assert p.done()


def test_the_leader_waits_for_followers_until_they_are_sent_or_skipped():
    p = plan()
    assert p.step(0.1, alive={"leader", "f1"}, listening=())[0] == ["f1"]
    assert p.step(1.0, alive={"leader", "f1"}, listening=())[0] == []
    send, lines = p.step(3.0, alive={"leader", "f1"}, listening=())
    assert any(ln.startswith("f2: not running") and ln.endswith("skipped") for ln in lines)
    assert p.skipped == ["f2"]
    assert send == ["leader"]


def test_a_sent_target_has_ended_only_when_token_and_subscriber_are_both_gone():
    p = plan(("f1",))
    p.step(0.0, alive={"f1"}, listening={"f1"})
    assert p.step(1.0, alive=(), listening={"f1"})[1] == []
    assert p.step(2.0, alive={"f1"}, listening=())[1] == []
    assert p.step(2.5, alive=(), listening=())[1] == ["f1: landed and ended after 2.5 s"]
    assert p.finish(90) == (0, [])


def test_nothing_running_is_exit_1_after_the_discovery_window():
    p = plan()
    p.step(0.5, alive=(), listening=())
    assert not p.all_sent()
    p.step(3.0, alive=(), listening=())
    assert p.all_sent() and p.done()
    assert p.finish(90) == (1, ["no target was running: nothing landed"])


def test_a_target_still_up_at_the_timeout_is_exit_1_and_named():
    p = plan(("f1",))
    p.step(0.0, alive={"f1"}, listening=())
    assert p.finish(60) == (1, ["f1: still up 60 s after its land command"])


def test_targets_outside_the_swarm_are_ignored():
    p = plan(("f1",))
    p.step(0.0, alive={"intruder"}, listening=())
    assert p.seen == set()
