import json
import math
from types import SimpleNamespace

import pytest
import torch
from sync_guard import forbid_host_sync

from sts_gym.sts.curriculum import AssistCurriculum

GATE = 1.2706
UP, DOWN = 1.30, 1.00  # head heights of a success / a failure


def _cur(num_envs=35, **kw):
    kw.setdefault("gate_height", GATE)
    return AssistCurriculum(num_envs, "cpu", **kw)


def _finish(cur, outcomes, steps=None):
    """Run one episode per env (all envs end together) with the given success flags."""
    h = torch.where(torch.tensor(outcomes), UP, DOWN)
    for _ in range(steps or cur.final_steps):
        cur.record_head_height(h)
    passed = cur.update(torch.ones(len(outcomes), dtype=torch.bool))
    cur.reset_envs(torch.ones(len(outcomes), dtype=torch.bool))
    return bool(passed)


def _lanes(cur, f):
    cur.f_max = f
    return cur.unlocked_lanes().nonzero().flatten().tolist()


@pytest.mark.parametrize(
    "f,lanes",
    [
        (200.0, [0]),
        (101.0, [0]),
        (100.0, [0, 1]),
        (81.0, [0, 1]),
        (80.0, [0, 1, 2, 3]),
        (60.0, [0, 1, 2, 3, 4, 5]),
        (40.0, [0, 1, 2, 3, 4, 5, 6, 7]),
        (20.0, [1, 2, 3, 4, 5, 6, 7]),
        (0.0, [1, 2, 3, 4, 5, 6, 7]),
    ],
)
def test_unlock_table_boundaries(f, lanes):
    assert _lanes(_cur(), f) == lanes


def test_initial_state():
    cur = _cur()
    assert float(cur.f_max) == 200.0 and float(cur.beta_max) == 1.0
    assert _lanes(cur, 200.0) == [0]
    assert int(cur.window_count) == 0 and int(cur.num_passes) == 0


def test_gate_21_of_35_passes_and_clears_window():
    cur = _cur()
    assert _finish(cur, [True] * 21 + [False] * 14)
    assert float(cur.f_max) == 180.0
    assert float(cur.beta_max) == pytest.approx(0.98)
    assert int(cur.num_passes) == 1
    assert float(cur.pass_rate) == pytest.approx(0.6)
    assert int(cur.window_count) == 0 and not bool(cur.window_buf.any())
    # the next pass needs 35 fresh episodes: 34 successes are not enough
    for _ in range(50):
        cur.record_head_height(torch.full((35,), UP))
    first34 = torch.arange(35) < 34
    assert not bool(cur.update(first34))
    assert int(cur.window_count) == 34
    assert bool(cur.update(~first34))
    assert int(cur.num_passes) == 2 and float(cur.f_max) == 160.0


def test_gate_20_of_35_does_not_pass():
    cur = _cur()
    assert not _finish(cur, [False] * 15 + [True] * 20)
    assert float(cur.f_max) == 200.0 and float(cur.beta_max) == 1.0
    assert int(cur.window_count) == 35
    assert float(cur.pass_rate) == pytest.approx(20 / 35)


def test_gate_needs_full_window_and_slides():
    cur = _cur(num_envs=1)
    for _ in range(34):
        assert not _finish(cur, [True])
    assert int(cur.window_count) == 34
    assert _finish(cur, [True])  # 35th completed episode fills the window
    assert int(cur.num_passes) == 1 and int(cur.window_count) == 0
    # sliding window: 35 failures, then successes push them out one by one
    for _ in range(35):
        assert not _finish(cur, [False])
    for i in range(20):
        assert not _finish(cur, [True]), i
    assert _finish(cur, [True])  # 21 successes + 14 failures
    assert int(cur.num_passes) == 2 and float(cur.f_max) == 160.0


def test_only_done_envs_count():
    cur = _cur(num_envs=4)
    h = torch.tensor([UP, UP, DOWN, UP])
    for _ in range(50):
        cur.record_head_height(h)
    cur.update(torch.tensor([True, False, True, False]))
    assert int(cur.window_count) == 2
    assert sorted(cur.window_buf[:2].tolist()) == [False, True]
    cur.update(torch.zeros(4, dtype=torch.bool))
    assert int(cur.window_count) == 2


def test_overflow_on_top_of_partial_window():
    c1 = _cur(num_envs=1)
    for _ in range(33):
        _finish(c1, [False])
    assert int(c1.window_count) == 33
    c3 = _cur(num_envs=3)
    c3.load_state_dict(c1.state_dict())
    # 33 failures + 3 successes = 36 -> the window holds 32 failures + 3 successes
    assert not _finish(c3, [True, True, True])
    assert int(c3.window_count) == 35 and int(c3.window_buf.sum()) == 3


def test_more_than_window_done_at_once_keeps_the_last():
    # 50 envs finish at once: the last 35 (by env index) are kept
    cur = _cur(num_envs=50)
    assert not _finish(cur, [True] * 15 + [False] * 35)
    assert int(cur.window_count) == 35 and int(cur.window_buf.sum()) == 0
    cur = _cur(num_envs=50)
    assert _finish(cur, [False] * 29 + [True] * 21)
    assert int(cur.num_passes) == 1
    cur = _cur(num_envs=50)
    assert not _finish(cur, [False] * 30 + [True] * 20)
    assert int(cur.window_buf.sum()) == 20


def test_ring_buffer_wraps_with_variable_counts():
    cur = _cur(num_envs=10)
    ref: list[bool] = []
    g = torch.Generator().manual_seed(1)
    for _ in range(40):
        done = torch.rand(10, generator=g) < 0.5
        ok = torch.rand(10, generator=g) < 0.45
        for _ in range(50):
            cur.record_head_height(torch.where(ok, UP, DOWN))
        passed = bool(cur.update(done))
        ref += ok[done].tolist()
        ref = ref[-35:]
        exp = len(ref) == 35 and sum(ref) >= 21
        assert passed == exp
        if passed:
            ref = []
        assert int(cur.window_count) == len(ref)
        assert int(cur.window_buf.sum()) == sum(ref)
        cur.reset_envs(done)


def test_floors_hold_after_many_passes():
    cur = _cur()
    for k in range(1, 31):
        assert _finish(cur, [True] * 35)
        assert float(cur.f_max) == max(200.0 - 20.0 * k, 0.0)
        assert float(cur.beta_max) == pytest.approx(max(1.0 - 0.02 * k, 0.6), abs=1e-6)
    assert float(cur.f_max) == 0.0
    assert float(cur.beta_max) == pytest.approx(0.6)
    assert float(cur.beta_max) >= 0.6 - 1e-7
    assert int(cur.num_passes) == 30
    assert _lanes(cur, float(cur.f_max)) == [1, 2, 3, 4, 5, 6, 7]


def test_head_buffer_final_mean():
    cur = _cur(num_envs=2, final_steps=50)
    for v in (1.0, 2.0, 3.0):
        cur.record_head_height(torch.tensor([v, 10 * v]))
    torch.testing.assert_close(cur.episode_final_mean(), torch.tensor([2.0, 20.0]))
    cur = _cur(num_envs=2, final_steps=50)
    for t in range(60):
        cur.record_head_height(torch.tensor([float(t), 1.0]))
    torch.testing.assert_close(cur.episode_final_mean(), torch.tensor([34.5, 1.0]))  # mean(10..59)
    # resetting env 0 only clears env 0
    cur.reset_envs(torch.tensor([True, False]))
    assert cur.episode_final_mean()[0] == 0.0
    cur.record_head_height(torch.tensor([5.0, 3.0]))
    cur.record_head_height(torch.tensor([7.0, 3.0]))
    torch.testing.assert_close(cur.episode_final_mean(), torch.tensor([6.0, (48 + 6) / 50]))
    # update does not clear the buffers
    cur.update(torch.tensor([True, True]))
    torch.testing.assert_close(cur.episode_final_mean(), torch.tensor([6.0, (48 + 6) / 50]))


def test_short_episode_success_uses_its_own_steps():
    # an episode of 10 steps is judged on those 10 steps only
    cur = _cur(num_envs=1)
    for _ in range(40):
        cur.record_head_height(torch.tensor([DOWN]))
    cur.update(torch.tensor([True]))
    cur.reset_envs(torch.tensor([True]))
    for _ in range(10):
        cur.record_head_height(torch.tensor([UP]))
    cur.update(torch.tensor([True]))
    assert cur.window_buf[:2].tolist() == [False, True]


def _drive(cur, g, steps, n):
    """Random episodes with per-env resets; returns the trace of curriculum states."""
    trace = []
    for _ in range(steps):
        h = 1.22 + 0.12 * torch.rand(n, generator=g)
        cur.record_head_height(h)
        done = torch.rand(n, generator=g) < 0.2
        cur.update(done)
        cur.reset_envs(done)
        trace.append(cur.state_dict())
    return trace


def test_state_dict_roundtrip_continues_identically():
    n = 16
    a = _cur(num_envs=n, final_steps=5)
    g = torch.Generator().manual_seed(3)
    _drive(a, g, 120, n)
    sd = a.state_dict()
    json.dumps(sd)  # plain Python values
    b = _cur(num_envs=n, final_steps=5)
    b.load_state_dict(json.loads(json.dumps(sd)))
    assert b.state_dict() == sd
    # head buffers are per-episode and not checkpointed: restart episodes in both
    a.reset_envs(torch.ones(n, dtype=torch.bool))
    ga, gb = torch.Generator().manual_seed(9), torch.Generator().manual_seed(9)
    ta, tb = _drive(a, ga, 300, n), _drive(b, gb, 300, n)
    assert ta == tb
    assert ta[-1]["num_passes"] > sd["num_passes"]  # the gate actually moved in the test


def test_sample_lanes_only_unlocked_and_uniform():
    cur = _cur()
    g = torch.Generator().manual_seed(0)
    cur.f_max = 70.0
    s = cur.sample_lanes(8000, generator=g)
    assert s.dtype == torch.long and s.shape == (8000,)
    counts = torch.bincount(s, minlength=8)
    assert counts[4:].sum() == 0
    assert torch.all((counts[:4] - 2000).abs() < 200)
    cur.f_max = 10.0
    s = cur.sample_lanes(4000, generator=g)
    assert not bool((s == 0).any()) and set(s.tolist()) == set(range(1, 8))
    # mask form: envs outside the mask keep their current lane
    current = torch.full((6,), 0, dtype=torch.long)
    mask = torch.tensor([True, False, True, False, True, False])
    s = cur.sample_lanes(mask, generator=g, current=current)
    assert s.shape == (6,)
    assert s[~mask].tolist() == [0, 0, 0] and bool((s[mask] >= 1).all())
    assert cur.sample_lanes(mask, generator=g).shape == (6,)


def test_schedule_off_unlocks_all_and_keeps_decay():
    cur = _cur(schedule=False)
    assert cur.unlocked_lanes().all()
    assert set(cur.sample_lanes(2000).tolist()) == set(range(8))
    assert _finish(cur, [True] * 35)
    assert float(cur.f_max) == 180.0 and float(cur.beta_max) == pytest.approx(0.98)
    cfg = SimpleNamespace(schedule_off=True, gate_height=GATE)
    assert AssistCurriculum(4, "cpu", cfg).unlocked_lanes().all()


def test_cfg_object_and_overrides():
    cfg = SimpleNamespace(f_max_init=120.0, window=5, pass_fraction=0.8, gate_height=GATE, unrelated=1)
    cur = AssistCurriculum(5, "cpu", cfg, beta_init=0.9)
    assert float(cur.f_max) == 120.0 and float(cur.beta_max) == pytest.approx(0.9)
    assert cur.window == 5 and cur.required_successes == 4
    assert _lanes(cur, 120.0) == [0]
    assert _finish(cur, [True, True, True, True, False])
    assert float(cur.f_max) == 100.0
    with pytest.raises(TypeError):
        AssistCurriculum(5, "cpu", bogus=1)


def test_custom_lane_table():
    cur = _cur(lane_table=[(50.0, [0]), (-math.inf, [0, 1, 2])], num_lanes=3)
    assert _lanes(cur, 60.0) == [0]
    assert _lanes(cur, 50.0) == [0, 1, 2]


def test_log_dict_and_eval_state():
    cur = _cur()
    cur.f_max = 70.0
    log = cur.log_dict()
    assert set(log) >= {
        "Curriculum/f_max",
        "Curriculum/beta_max",
        "Curriculum/num_unlocked_lanes",
        "Curriculum/highest_lane",
        "Curriculum/gate_pass_rate",
        "Curriculum/num_passes",
    }
    for v in log.values():
        assert isinstance(v, torch.Tensor) and v.dim() == 0 and v.is_floating_point()
    assert float(log["Curriculum/num_unlocked_lanes"]) == 4.0
    assert float(log["Curriculum/highest_lane"]) == 3.0
    ref = cur.f_max
    cur.set_eval_state(f_max=0.0, beta_max=0.6)
    assert ref is cur.f_max and float(ref) == 0.0  # in-place: env references stay valid
    assert float(cur.beta_max) == pytest.approx(0.6)
    cur.set_eval_state()
    assert float(cur.beta_max) == pytest.approx(0.6)


def test_step_path_does_not_sync():
    n = 40
    cur = _cur(num_envs=n, window=5)
    lanes = cur.sample_lanes(n)
    g = torch.Generator().manual_seed(0)
    with forbid_host_sync():
        for _ in range(60):
            cur.record_head_height(1.25 + 0.1 * torch.rand(n, generator=g))
            done = torch.rand(n, generator=g) < 0.1
            cur.update(done)
            cur.reset_envs(done)
            lanes = cur.sample_lanes(done, generator=g, current=lanes)
            cur.unlocked_lanes()
            cur.log_dict()
            cur.episode_final_mean()
    assert int(cur.num_passes) > 0


def test_after_a_pass_only_episodes_started_under_the_new_assist_count():
    n = 70
    cur = _cur(num_envs=n, final_steps=5)
    for _ in range(5):
        cur.record_head_height(torch.full((n,), UP))
    first, second = torch.zeros(n, dtype=torch.bool), torch.zeros(n, dtype=torch.bool)
    first[:35], second[35:] = True, True
    assert bool(cur.update(first)) and int(cur.num_passes) == 1
    cur.reset_envs(first)
    # The other 35 episodes began before the pass (under 200 N): they must not pass the gate for 180 N.
    assert not bool(cur.update(second)) and int(cur.window_count) == 0
    cur.reset_envs(second)
    for _ in range(5):
        cur.record_head_height(torch.full((n,), UP))
    assert bool(cur.update(first)) and int(cur.num_passes) == 2
    assert float(cur.f_max) == pytest.approx(160.0)


def test_fresh_episode_rule_can_be_switched_off():
    n = 70
    cur = _cur(num_envs=n, final_steps=5, fresh_episodes_only=False)
    for _ in range(5):
        cur.record_head_height(torch.full((n,), UP))
    first = torch.arange(n) < 35
    assert bool(cur.update(first)) and bool(cur.update(~first)) and int(cur.num_passes) == 2
