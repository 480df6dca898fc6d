"""Algorithm 1's clock: map/refine ticks, the fixed-step detection and the lazy-map lookahead,
against references worked out by hand at the paper's SimpleNav rates (10 Hz map, 3 Hz refine,
a 40 Hz control step)."""
import numpy as np
import pytest

from gpcbf_gym.filters import Algorithm1Clock, SchedulerConfig

DT = 0.025  # the env's 40 Hz step


def _drive(clock, steps, dt=DT):
    return [clock.advance(k * dt) for k in range(1, steps + 1)]


def test_ticks_at_the_paper_rates():
    """Map ticks every 0.1 s reach the 40 Hz calls k = 4, 8, ..., 40; refine ticks at 1/3, 2/3,
    1 s reach the first call at or after them: k = 14 (0.35 s), 27 (0.675 s), 40 (1.0 s)."""
    clock = Algorithm1Clock(SchedulerConfig(map_hz=10.0, refine_hz=3.0))
    clock.reset(0.0)
    ticks = _drive(clock, 40)
    assert [k for k, tk in enumerate(ticks, 1) if tk.map_due] == list(range(4, 41, 4))
    assert [k for k, tk in enumerate(ticks, 1) if tk.refine_due] == [14, 27, 40]
    # the map tick after each map call, and the refine tick pending when each refine came
    assert [round(tk.next_map_t, 9) for tk in ticks if tk.map_due] == [round(0.1 * (m + 1), 9) for m in range(1, 11)]
    assert [round(tk.refine_t, 9) for tk in ticks if tk.refine_due] == [round(1 / 3, 9), round(2 / 3, 9), 1.0]
    assert clock.next_map_t == pytest.approx(1.1) and clock.next_refine_t == pytest.approx(4 / 3)


def test_fixed_step_is_seen_from_the_second_call_on():
    """The first call after a reset has one interval, not two that agree: no fixed step yet.
    A changed interval breaks it for the call that changes it and the one after."""
    clock = Algorithm1Clock(SchedulerConfig())
    clock.reset(0.0)
    times = [0.025, 0.05, 0.075, 0.125, 0.175, 0.2]
    steps = [clock.advance(t).step for t in times]
    assert steps[0] is None
    assert steps[1] == pytest.approx(0.025) and steps[2] == pytest.approx(0.025)
    assert steps[3] is None  # 0.05 after 0.025
    assert steps[4] == pytest.approx(0.05)
    assert steps[5] is None


def test_a_long_step_skips_the_ticks_it_jumped_over():
    clock = Algorithm1Clock(SchedulerConfig(map_hz=10.0, refine_hz=3.0))
    clock.reset(1.0)
    tick = clock.advance(1.55)
    assert tick.map_due and tick.refine_due
    assert tick.next_map_t == pytest.approx(1.6)  # 1.1 ... 1.5 are spent at once
    assert clock.next_refine_t == pytest.approx(1.0 + 2 / 3)
    assert not clock.advance(1.575).map_due


@pytest.mark.parametrize("pipelined, read_at", [
    # with async_map a scan taken at map tick t reaches the barrier at t + 0.1 and is replaced at
    # t + 0.2 (the map comes before the refine in one call); refines at 0.35, 0.675, 1.0 s
    (True, [0.2, 0.5, 0.9]),
    # without, it is in the barrier from t until t + 0.1
    (False, [0.3, 0.6, 1.0]),
])
def test_map_read_at_the_paper_rates(pipelined, read_at):
    """Which scans' maps a refine reads, worked out by hand for t = 0.1 ... 1.0 s (see the
    parameters): 3 in 10. An unread scan's judgement expects the next map call 0.1 s later."""
    clock = Algorithm1Clock(SchedulerConfig(map_hz=10.0, refine_hz=3.0))
    clock.reset(0.0)
    read = {}
    for k in range(1, 41):
        tick = clock.advance(k * DT)
        if tick.map_due and tick.step is not None:
            r, next_call = clock.map_read(tick, pipelined)
            read[round(tick.t, 9)] = r
            if not r:
                assert next_call == pytest.approx(tick.t + 0.1)
    assert sorted(read) == [round(0.1 * m, 9) for m in range(1, 11)]
    assert [t for t, r in sorted(read.items()) if r] == [round(t, 9) for t in read_at]


def test_every_map_is_read_when_refines_are_faster_than_maps():
    clock = Algorithm1Clock(SchedulerConfig(map_hz=2.0, refine_hz=3.0))
    clock.reset(0.0)
    judged = []
    for k in range(1, 200):
        tick = clock.advance(k * DT)
        if tick.map_due and tick.step is not None:
            judged += [clock.map_read(tick, p)[0] for p in (True, False)]
    assert len(judged) > 10 and all(judged)


def test_map_read_needs_a_fixed_step():
    clock = Algorithm1Clock(SchedulerConfig())
    clock.reset(0.0)
    tick = clock.advance(0.1)  # the first call: no fixed step yet
    assert tick.map_due and tick.step is None
    with pytest.raises(ValueError, match="fixed step"):
        clock.map_read(tick, True)


def test_an_expected_map_call_is_checked_once():
    clock = Algorithm1Clock(SchedulerConfig())
    assert not clock.prediction_broken(0.3)  # nothing expected
    clock.expect_map_call(0.2)
    assert not clock.prediction_broken(0.2 + 1e-12)
    assert not clock.prediction_broken(None)  # spent
    clock.expect_map_call(0.2)
    assert clock.prediction_broken(0.3)  # late
    clock.expect_map_call(0.2)
    assert clock.prediction_broken(None)  # no scan
    clock.expect_map_call(0.2)
    clock.reset(0.0)
    assert not clock.prediction_broken(0.5)  # a reset forgets it


def test_the_clock_agrees_with_the_loop_it_replaces():
    """Irregular calls (jittered stamps): the ticks match a direct transcription of Algorithm 1's
    loop, tick for tick."""
    cfg = SchedulerConfig(map_hz=10.0, refine_hz=3.0)
    clock = Algorithm1Clock(cfg)
    clock.reset(0.0)
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(0.005, 0.06, 300))
    next_m, next_r, eps = 0.1, 1 / 3, 1e-9
    for t in times:
        tick = clock.advance(float(t))
        map_due, refine_due = t + eps >= next_m, t + eps >= next_r
        while next_m <= t + eps:
            next_m += 0.1
        while next_r <= t + eps:
            next_r += 1 / 3
        assert (tick.map_due, tick.refine_due) == (map_due, refine_due)
        assert (clock.next_map_t, clock.next_refine_t) == (next_m, next_r)
