"""bd_ros.nodes.schedule_client: when a controller's schedule counts as started, ended or lost."""
from bd_ros.core.world.schedule import ForcingSchedule
from bd_ros.nodes import schedule_client
from bd_ros.nodes.schedule_client import SentSchedule

S = 1_000_000_000


def sent(monkeypatch, wall):
    """A 10 s schedule planned from poses stamped 100 s, sent at wall time ``wall[0]``."""
    monkeypatch.setattr(schedule_client.time, 'monotonic', lambda: wall[0])
    sched = ForcingSchedule.from_segments([(4.0, (300.0, 40.0, 1e-5)), (6.0, (-300.0, 40.0, 1e-5))])
    s = SentSchedule.of(sched, 100 * S)
    s.wall_s = wall[0]
    return s


def test_start_and_end_come_from_forcing_applied(monkeypatch):
    s = sent(monkeypatch, [0.0])
    assert not s.on_applied(99 * S, (300.0, 40.0, 1e-5))       # before the poses: not it
    assert not s.on_applied(101 * S, (1.0, 2.0, 3.0))          # another forcing
    assert s.on_applied(101 * S, (300.0, 40.0, 1e-5))
    assert not s.ended_by(110 * S) and s.ended_by(111 * S)
    assert s.executed_s(105 * S) == 4.0 and s.executed_s(200 * S) == 10.0


def test_a_slow_delivery_while_the_clock_waits_is_never_a_loss(monkeypatch):
    """In lockstep the clock waits at the poses the plan was made from: however many wall
    seconds pass, poses stamped there do not make the schedule lost (a second plan from the
    same poses would change the run)."""
    wall = [0.0]
    s = sent(monkeypatch, wall)
    wall[0] = 10 * schedule_client.START_TIMEOUT_S
    assert not s.lost_by(100 * S)
    # The clock moved on without the schedule (rejected; the lockstep time-out let time go on):
    # lost, but only once the wall time-out has passed too.
    assert s.lost_by(100 * S + 1)
    wall[0] = schedule_client.START_TIMEOUT_S / 2
    assert not s.lost_by(150 * S)
    # Once started it is never lost.
    wall[0] = 10 * schedule_client.START_TIMEOUT_S
    s.on_applied(100 * S, (300.0, 40.0, 1e-5))
    assert not s.lost_by(150 * S)
