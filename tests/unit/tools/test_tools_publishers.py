"""PublisherTracker: two publishers at once on a single-producer key are flagged; a restart is not."""

from __future__ import annotations

from services.tools.publishers import PublisherTracker, warning_text


def test_two_interleaved_sources_are_flagged():
    t = PublisherTracker("robot", window_s=5.0)
    for i in range(10):
        t.on_sample("robot/scan", "zid-a", i * 0.1)
        t.on_sample("robot/scan", "zid-b", i * 0.1 + 0.05)
        t.on_sample("robot/pose", "zid-c", i * 0.1)
    assert t.shared_keys(1.0) == {"scan": 2}
    assert t.publishers(1.0) == {"pose": 1, "scan": 2}
    assert "scan (2 publishers)" in warning_text(t.shared_keys(1.0))
    assert t.shared_keys(20.0) == {} and warning_text({}) == ""


def test_a_restarted_publisher_is_not_a_second_one():
    t = PublisherTracker("robot", window_s=5.0)
    for i in range(10):
        t.on_sample("robot/scan", "old-sim", i * 0.1)
    for i in range(10):
        t.on_sample("robot/scan", "new-sim", 2.0 + i * 0.1)
    assert t.publishers(3.0) == {"scan": 2}
    assert t.shared_keys(3.0) == {}


def test_keys_many_parties_put_and_unstamped_samples_are_ignored():
    t = PublisherTracker("robot")
    for source in ("tui", "cli", "planner"):
        t.on_sample("robot/goal", source, 0.0)
        t.on_sample("robot/cmd_vel", source, 0.0)
    t.on_sample("robot/scan", None, 0.0)
    t.on_sample("robot/scan", None, 0.0)
    assert t.shared_keys(0.1) == {}
