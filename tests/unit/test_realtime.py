"""The real-time loop's absolute-deadline schedule and its report of what the OS granted."""
import os

from hypothesis import given, settings, strategies as st

from landing_contract import realtime


class FakeTime:
    """A clock that a sleep advances by exactly its argument and a read by `tick`."""

    def __init__(self, tick: float):
        self.now, self.tick = 0.0, tick

    def clock(self) -> float:
        self.now += self.tick
        return self.now

    def sleep(self, s: float) -> None:
        self.now += s


@settings(max_examples=200, deadline=None)
@given(work=st.lists(st.floats(0.0, 3e-3), min_size=1, max_size=60),
       tick=st.floats(1e-7, 2e-5))
def test_deadlines_never_return_early_and_do_not_drift(work, tick):
    """Each wait ends at or after its deadline; deadlines stay on the k * period grid whatever
    the work between them, as long as no step overruns 100 periods (then the grid restarts)."""
    ft = FakeTime(tick)
    d = realtime.Deadlines(1e-3, clock=ft.clock, sleep=ft.sleep)
    start = d.next
    for k, w in enumerate(work):
        ft.now += w                               # the step's work
        due = d.next
        late = d.wait()
        assert ft.now >= due
        assert abs(late - (ft.now - due)) < 1e-12
        assert abs(d.next - (start + (k + 1) * 1e-3)) < 1e-9


def test_a_long_stall_restarts_the_grid_instead_of_bursting():
    ft = FakeTime(1e-6)
    d = realtime.Deadlines(1e-3, clock=ft.clock, sleep=ft.sleep)
    ft.now += 0.5                                 # 500 periods stalled
    d.wait()
    assert d.next - ft.now <= 1e-3 + 1e-6         # the next deadline is one period away


def test_switched_off_grant_says_so_and_changes_nothing():
    before = os.sched_getscheduler(0), os.sched_getaffinity(0)
    g = realtime.acquire("autopilot", enabled=False)
    assert (os.sched_getscheduler(0), os.sched_getaffinity(0)) == before
    line = g.line()
    assert line.startswith("autopilot real time: SCHED_OTHER") and "SITL_RT=0" in line


def test_grant_line_names_every_refusal():
    g = realtime.Grant("vehicle", refused=("SCHED_FIFO: Operation not permitted", "mlockall: nope"))
    line = g.line()
    assert "SCHED_OTHER" in line and "on any CPU" in line and "memory not locked" in line
    assert "SCHED_FIFO: Operation not permitted" in line and "mlockall: nope" in line


def test_what_the_grant_says_is_what_the_thread_got():
    """In a child process (the class and core stay with it): the line agrees with the kernel."""
    import subprocess
    import sys
    code = ("import os; from landing_contract import realtime as r; g = r.acquire('vehicle'); "
            "print(g.line()); print(os.sched_getscheduler(0) == os.SCHED_FIFO, sorted(os.sched_getaffinity(0)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    line, facts = out.stdout.splitlines()[-2:]
    fifo, cpus = facts.split(" ", 1)
    assert ("SCHED_FIFO priority 80" in line) == (fifo == "True")
    if "on CPU " in line:
        assert cpus == f"[{line.split('on CPU ')[1].split(',')[0]}]"
