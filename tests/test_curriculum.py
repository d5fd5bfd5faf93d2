"""AssistCurriculum as levels of assist force, action bound and chair lanes (sts_gym/tasks/g1_sts/curriculum.py)."""

import json
import math
import warnings
from types import SimpleNamespace

import pytest
import torch
from sync_guard import forbid_host_sync

from sts_gym.tasks.g1_sts.curriculum import AssistCurriculum, num_levels_for

GATE = 1.2706
UP, DOWN = 1.30, 1.00  # head heights of a success / a failure
OLD_STATE = {
    "f_max": 60.0,
    "beta_max": 0.86,
    "window_buffer": [True] * 3 + [False] * 32,
    "window_count": 3,
    "num_passes": 7,
}  # the single-gate curriculum after 7 passes of beta_step 0.02


def _cur(num_envs=35, **kw):
    kw.setdefault("gate_height", GATE)
    return AssistCurriculum(num_envs, "cpu", **kw)


def _heights(outcomes):
    return torch.where(torch.as_tensor(outcomes, dtype=torch.bool), UP, DOWN)


def _finish(cur, outcomes, done=None, certified=None, steps=None):
    """Hold each env's head at UP (True) or DOWN for `steps` (default final_steps) steps, then end the episodes
    of the `done` envs (default: all) and reset them, in the env's call order."""
    done = torch.ones(cur.num_envs, dtype=torch.bool) if done is None else torch.as_tensor(done, dtype=torch.bool)
    h = _heights(outcomes)
    for _ in range(steps or cur.final_steps):
        cur.record_head_height(h)
    cur.update(done, certified)
    cur.reset_envs(done)


def _levels(cur):
    return cur.level.tolist()


def _lanes(cur, env=0):
    return cur.unlocked_lanes()[env].nonzero().flatten().tolist()


# ---- the levels table
def test_default_levels():
    cur = _cur(4)
    assert cur.num_levels == 21 and cur.top_level == 20
    assert cur.f_of_level.tolist() == [200.0 - 20.0 * k for k in range(11)] + [0.0] * 10
    torch.testing.assert_close(cur.beta_of_level, torch.tensor([1.0 - 0.02 * k for k in range(21)]))
    assert _levels(cur) == [0] * 4 and cur.f_max.tolist() == [200.0] * 4 and cur.beta_max.tolist() == [1.0] * 4
    cur = _cur(4, beta_step=0.04)  # both floors are reached at the same level
    assert cur.num_levels == 11
    assert cur.f_of_level.tolist() == [200.0 - 20.0 * k for k in range(11)]
    torch.testing.assert_close(cur.beta_of_level, torch.tensor([1.0 - 0.04 * k for k in range(11)]))


def test_num_levels_for():
    assert num_levels_for(200, 20, 0, 1.0, 0.02, 0.6) == 21
    assert num_levels_for(200, 20, 0, 1.0, 0.04, 0.6) == 11
    assert num_levels_for(200, 30, 0, 1.0, 0.0, 0.6) == 8  # ceil(200 / 30) steps
    assert num_levels_for(1.0, 0.1, 0.7, 1.0, 0.0, 0.6) == 4  # (1.0 - 0.7) / 0.1 is 3.0000000000000004
    assert num_levels_for(0.0, 0.0, 0.0, 1.0, 0.1, 0.7) == 4
    assert num_levels_for(200, 0, 0, 1.0, 0.04, 0.6) == 11  # F fixed: beta alone sets the count
    assert num_levels_for(200, 0, 0, 1.0, 0.0, 0.6) == 1
    cur = _cur(2, f_max_step=0.0, beta_step=0.0)
    assert cur.num_levels == 1 and cur.f_of_level.tolist() == [200.0] and cur.beta_of_level.tolist() == [1.0]
    cur = _cur(2, f_max_step=30.0, beta_step=0.1)  # F sets the count, beta stays on its floor
    assert cur.f_of_level.tolist() == [200.0, 170.0, 140.0, 110.0, 80.0, 50.0, 20.0, 0.0]
    torch.testing.assert_close(cur.beta_of_level, torch.tensor([1.0, 0.9, 0.8, 0.7, 0.6, 0.6, 0.6, 0.6]))


# ---- the head-height buffer
def test_head_buffer_final_mean():
    cur = _cur(num_envs=2, final_steps=50)
    for v in (1.0, 2.0, 3.0):
        cur.record_head_height(torch.tensor([v, 10 * v]))
    torch.testing.assert_close(cur.episode_final_mean(), torch.tensor([2.0, 20.0]))
    cur = _cur(num_envs=2, final_steps=50)
    for t in range(60):
        cur.record_head_height(torch.tensor([float(t), 1.0]))
    torch.testing.assert_close(cur.episode_final_mean(), torch.tensor([34.5, 1.0]))  # mean(10..59)
    cur.reset_envs(torch.tensor([True, False]))  # clears env 0 only
    assert cur.episode_final_mean()[0] == 0.0
    cur.record_head_height(torch.tensor([5.0, 3.0]))
    cur.record_head_height(torch.tensor([7.0, 3.0]))
    torch.testing.assert_close(cur.episode_final_mean(), torch.tensor([6.0, (48 + 6) / 50]))
    cur.update(torch.tensor([True, True]))  # update does not clear the buffers
    torch.testing.assert_close(cur.episode_final_mean(), torch.tensor([6.0, (48 + 6) / 50]))


def test_short_episode_is_judged_on_its_own_steps():
    cur = _cur(num_envs=1)
    _finish(cur, [False], steps=40)
    assert _levels(cur) == [0]
    _finish(cur, [True], steps=10)  # 10 steps at UP: a success (40 old DOWN steps would make it a failure)
    assert _levels(cur) == [1]


# ---- per_env mode
def test_per_env_done_envs_move_one_level_and_values_follow():
    cur = _cur(4, final_steps=3)
    some = [True, True, False, False]
    _finish(cur, [True, False, True, False], done=some)
    assert _levels(cur) == [1, 0, 0, 0]  # up; down floored at 0; not done: unchanged whatever the height
    _finish(cur, [True, True, True, True], done=some)
    assert _levels(cur) == [2, 1, 0, 0]
    _finish(cur, [False, True, False, True], done=some)
    assert _levels(cur) == [1, 2, 0, 0]
    assert cur.f_max.tolist() == [180.0, 160.0, 200.0, 200.0]
    torch.testing.assert_close(cur.beta_max, torch.tensor([0.98, 0.96, 1.0, 1.0]))


def test_per_env_level_is_capped_at_the_top():
    cur = _cur(2, final_steps=1, beta_step=0.04)
    for _ in range(cur.top_level + 3):
        _finish(cur, [True, False])
    assert _levels(cur) == [10, 0]
    assert cur.f_max.tolist() == [0.0, 200.0]
    torch.testing.assert_close(cur.beta_max, torch.tensor([0.6, 1.0]))
    _finish(cur, [False, True])
    assert _levels(cur) == [9, 1]


def test_uncertified_success_counts_as_failure():
    cur = _cur(3, final_steps=2)
    _finish(cur, [True] * 3)
    _finish(cur, [True, True, False], certified=torch.tensor([True, False, True]))
    assert _levels(cur) == [2, 0, 0]


# ---- global mode
def test_global_window_grows_with_the_population():
    assert _cur(100, mode="global").window == 35
    assert _cur(141, mode="global").window == 36  # ceil(0.25 * 141)
    assert _cur(200, mode="global", window=60).window == 60
    cur = _cur(200, mode="global", final_steps=1)
    assert cur.window == 50 and cur.required_successes == 30 and cur.fall_back_successes == 15
    _finish(cur, [True] * 200, done=torch.arange(200) < 49)
    assert int(cur.window_count) == 49 and _levels(cur) == [0] * 200
    _finish(cur, [True] * 200, done=torch.arange(200) == 199)
    assert _levels(cur) == [1] * 200


def test_global_gate_21_of_35_moves_every_env_up_and_clears_the_window():
    cur = _cur(35, mode="global")
    assert cur.required_successes == 21 and cur.fall_back_successes == 10
    _finish(cur, [True] * 21 + [False] * 14)
    assert _levels(cur) == [1] * 35 and cur.f_max.tolist() == [180.0] * 35
    torch.testing.assert_close(cur.beta_max, torch.full((35,), 0.98))
    assert int(cur.num_passes) == 1 and float(cur.pass_rate) == pytest.approx(0.6)
    assert int(cur.window_count) == 0 and not bool(cur.window_buf.any())
    first34 = torch.arange(35) < 34  # the next pass needs 35 fresh episodes
    _finish(cur, [True] * 35, done=first34)
    assert int(cur.window_count) == 34 and _levels(cur) == [1] * 35
    _finish(cur, [True] * 35, done=~first34)
    assert int(cur.num_passes) == 2 and _levels(cur) == [2] * 35


@pytest.mark.parametrize("successes,move", [(35, 1), (21, 1), (20, 0), (11, 0), (10, -1), (0, -1)])
def test_global_pass_and_fall_back_thresholds(successes, move):
    cur = _cur(35, mode="global", final_steps=1)
    _finish(cur, [True] * 35)  # level 1, so that a fall back shows
    _finish(cur, [True] * successes + [False] * (35 - successes))
    assert _levels(cur) == [1 + move] * 35
    assert int(cur.window_count) == (35 if move == 0 else 0)
    assert float(cur.pass_rate) == pytest.approx(successes / 35)
    assert int(cur.num_passes) == 1 + (move == 1)


def test_global_fall_back_is_floored_at_level_0():
    cur = _cur(35, mode="global", final_steps=1)
    _finish(cur, [False] * 35)
    assert _levels(cur) == [0] * 35 and int(cur.window_count) == 0


def test_global_gate_needs_a_full_window_and_slides():
    cur = _cur(num_envs=1, mode="global", final_steps=1)
    for _ in range(34):
        _finish(cur, [True])
    assert int(cur.window_count) == 34 and _levels(cur) == [0]
    _finish(cur, [True])  # the 35th episode fills the window
    assert _levels(cur) == [1] and int(cur.window_count) == 0
    for ok in [False] * 24 + [True] * 11:  # 11 of 35: neither a pass nor a fall back
        _finish(cur, [ok])
    assert int(cur.window_count) == 35 and _levels(cur) == [1]
    for _ in range(9):  # each success pushes the oldest failure out: 12 .. 20 of 35
        _finish(cur, [True])
        assert _levels(cur) == [1]
    _finish(cur, [True])  # 21 of 35
    assert _levels(cur) == [2] and int(cur.num_passes) == 2


def test_global_overflow_on_top_of_a_partial_window():
    cur = _cur(3, mode="global", final_steps=1)
    for ok in [True] * 4 + [False] * 7:  # 33 episodes: 12 successes, then 21 failures
        _finish(cur, [ok] * 3)
    assert int(cur.window_count) == 33
    _finish(cur, [True] * 3)  # 36 episodes: the oldest success drops out, 14 of 35 stay
    assert int(cur.window_count) == 35 and int(cur.window_buf.sum()) == 14 and _levels(cur) == [0] * 3


def test_global_more_done_than_the_window_keeps_the_last():
    cur = _cur(num_envs=50, mode="global")  # the last 35 by env index are kept
    _finish(cur, [False] * 29 + [True] * 21)  # the first 35 would be a fall back, the last 35 pass
    assert _levels(cur) == [1] * 50
    cur = _cur(num_envs=50, mode="global")
    _finish(cur, [False] * 30 + [True] * 20)
    assert int(cur.window_count) == 35 and int(cur.window_buf.sum()) == 20


def test_global_counts_only_episodes_begun_at_the_current_level():
    n = 70
    cur = _cur(n, mode="global", final_steps=5)
    first = torch.arange(n) < 35
    _finish(cur, [True] * n, done=first)
    assert _levels(cur) == [1] * n and cur.episode_start_level.tolist() == [1] * 35 + [0] * 35
    _finish(cur, [True] * n, done=~first)  # begun at level 0: they don't count for level 1
    assert int(cur.window_count) == 0 and _levels(cur) == [1] * n
    assert cur.episode_start_level.tolist() == [1] * n
    _finish(cur, [True] * n, done=first)
    assert _levels(cur) == [2] * n and float(cur.f_max[0]) == 160.0


def test_global_window_matches_a_reference_ring_buffer():
    n = 10
    cur = _cur(n, mode="global", final_steps=1)
    g = torch.Generator().manual_seed(1)
    ref, level, start, moves = [], 0, [0] * n, []
    for _ in range(400):
        done = torch.rand(n, generator=g) < 0.5
        ok = torch.rand(n, generator=g) < 0.45
        _finish(cur, ok, done=done)
        ref = (ref + [o for o, d, s in zip(ok.tolist(), done.tolist(), start) if d and s == level])[-35:]
        full = len(ref) == 35
        step = 1 if full and sum(ref) >= 21 else -1 if full and sum(ref) <= 10 else 0
        if step:
            ref, level = [], min(max(level + step, 0), cur.top_level)
            moves.append(step)
        start = [level if d else s for d, s in zip(done.tolist(), start)]
        assert _levels(cur) == [level] * n
        assert int(cur.window_count) == len(ref) and int(cur.window_buf.sum()) == sum(ref)
    assert 1 in moves and -1 in moves


# ---- lanes
@pytest.mark.parametrize(
    "level,lanes",
    [
        (0, [0]),
        (4, [0]),
        (5, [0, 1]),
        (6, [0, 1, 2, 3]),
        (7, list(range(6))),
        (8, list(range(8))),
        (9, list(range(1, 8))),
        (20, list(range(1, 8))),
    ],
)
def test_table_1_lanes_of_the_default_levels(level, lanes):
    assert _cur(1).lanes_of_level[level].nonzero().flatten().tolist() == lanes


@pytest.mark.parametrize(
    "f,lanes",
    [
        (101.0, [0]),
        (100.0, [0, 1]),
        (81.0, [0, 1]),
        (80.0, [0, 1, 2, 3]),
        (60.0, list(range(6))),
        (40.0, list(range(8))),
        (20.0, list(range(1, 8))),
        (0.0, list(range(1, 8))),
    ],
)
def test_table_1_boundaries(f, lanes):
    assert _lanes(_cur(1, f_max_init=f)) == lanes  # level 0 at F = f


def test_lanes_follow_each_envs_level_and_are_uniform():
    n, half = 4000, torch.arange(4000) >= 2000
    cur = _cur(n, final_steps=1)
    for r in range(9):  # first half to level 6 (lanes 0..3), second half to level 9 (lanes 1..7)
        _finish(cur, [True] * n, done=half | (r < 6))
    assert _levels(cur) == [6] * 2000 + [9] * 2000
    s = cur.sample_lanes(n, generator=torch.Generator().manual_seed(0))
    assert s.dtype == torch.long and s.shape == (n,)
    low, high = torch.bincount(s[~half], minlength=8), torch.bincount(s[half], minlength=8)
    assert low[4:].sum() == 0 and bool(((low[:4] - 500).abs() < 100).all())
    assert high[0] == 0 and bool(((high[1:] - 2000 / 7).abs() < 60).all())
    with pytest.raises(ValueError):
        cur.sample_lanes(10)


def test_schedule_off_unlocks_all_lanes_and_keeps_the_decay():
    cur = _cur(400, schedule=False, final_steps=1)
    assert cur.lanes_of_level.all() and cur.unlocked_lanes().all()
    assert set(cur.sample_lanes(400, generator=torch.Generator().manual_seed(0)).tolist()) == set(range(8))
    _finish(cur, [True] * 400)
    assert cur.f_max.tolist() == [180.0] * 400 and cur.unlocked_lanes().all()
    torch.testing.assert_close(cur.beta_max, torch.full((400,), 0.98))


# ---- config
def test_cfg_object_and_overrides():
    cfg = SimpleNamespace(mode="global", f_max_init=120.0, window=5, pass_fraction=0.8, gate_height=GATE, unrelated=1)
    cur = AssistCurriculum(5, "cpu", cfg, beta_init=0.9)
    assert cur.f_max.tolist() == [120.0] * 5 and float(cur.beta_max[0]) == pytest.approx(0.9)
    assert cur.window == 5 and cur.required_successes == 4 and _lanes(cur) == [0]
    _finish(cur, [True, True, True, True, False])
    assert cur.f_max.tolist() == [100.0] * 5

    class Cfg:  # legged_gym-style config class, and a mapping
        f_max_step = 50.0

    assert AssistCurriculum(2, "cpu", Cfg).f_of_level[:5].tolist() == [200.0, 150.0, 100.0, 50.0, 0.0]
    assert AssistCurriculum(2, "cpu", {"mode": "global", "window": 7}).window == 7
    with pytest.raises(TypeError):
        AssistCurriculum(5, "cpu", bogus=1)
    with pytest.raises(ValueError):
        AssistCurriculum(5, "cpu", mode="nope")


def test_custom_lane_table():
    table = [(50.0, [0]), (-math.inf, [0, 1, 2])]
    assert _lanes(_cur(1, lane_table=table, num_lanes=3, f_max_init=60.0)) == [0]
    assert _lanes(_cur(1, lane_table=table, num_lanes=3, f_max_init=50.0)) == [0, 1, 2]
    for bad in ([(50.0, [0, 3])], [(50.0, [])], [(50.0, [-1])], []):
        with pytest.raises(ValueError):
            _cur(1, lane_table=bad, num_lanes=3)


# ---- evaluation
@pytest.mark.parametrize("mode,beta", [("per_env", 0.6), ("global", 0.98)])
def test_freeze_sets_the_eval_state_and_stops_updates(mode, beta):
    cur = _cur(35, mode=mode, final_steps=1)
    _finish(cur, [True] * 35)  # every env at level 1 (beta 0.98); per_env is evaluated at the top level's beta
    f_ref, b_ref = cur.f_max, cur.beta_max
    cur.freeze()
    assert cur.f_max is f_ref and cur.beta_max is b_ref  # in place: the env's references stay valid
    assert cur.eval_beta_max() == pytest.approx(beta)
    for _ in range(2):
        assert cur.f_max.tolist() == [0.0] * 35
        torch.testing.assert_close(cur.beta_max, torch.full((35,), beta))
        _finish(cur, [True] * 35)
    cur.freeze(f_max=50.0, beta_max=0.7)
    assert cur.f_max.tolist() == [50.0] * 35 and float(cur.beta_max[0]) == pytest.approx(0.7)


# ---- checkpoints
def test_state_dict_roundtrip_same_num_envs():
    a = _cur(8)
    a.level.copy_(torch.tensor([0, 0, 3, 3, 3, 7, 20, 20]))
    sd = json.loads(json.dumps(a.state_dict()))  # plain Python values
    b = _cur(8)
    b.load_state_dict(sd)
    assert sorted(_levels(b)) == [0, 0, 3, 3, 3, 7, 20, 20]
    assert torch.equal(b.f_max, b.f_of_level[b.level]) and torch.equal(b.beta_max, b.beta_of_level[b.level])
    assert torch.equal(b.episode_start_level, b.level)
    assert b.state_dict() == sd


@pytest.mark.parametrize("n_load", [16, 4])
def test_state_dict_spreads_levels_over_another_num_envs(n_load):
    a = _cur(8)
    a.level.copy_(torch.tensor([0, 0, 2, 2, 5, 5, 5, 5]))
    b = _cur(n_load)
    b.load_state_dict(a.state_dict())
    frac = torch.bincount(b.level, minlength=b.num_levels).double() / n_load
    assert frac.tolist() == (torch.bincount(a.level, minlength=a.num_levels).double() / 8).tolist()


def test_load_state_dict_rejects_another_curriculum():
    with pytest.raises(ValueError, match="mode is 'per_env'"):
        _cur(4, mode="global").load_state_dict(_cur(4).state_dict())
    with pytest.raises(ValueError, match="has 11 levels"):
        _cur(4).load_state_dict(_cur(4, beta_step=0.04).state_dict())


@pytest.mark.parametrize(
    "f,beta,level", [(200.0, 1.0, 0), (100.0, 0.9, 5), (95.0, 0.9, 5), (0.0, 0.7, 15), (0.0, 0.6, 20)]
)
def test_old_single_gate_state_loads_at_the_nearest_level(f, beta, level):
    cur = _cur(4)
    cur.load_state_dict({**OLD_STATE, "f_max": f, "beta_max": beta})
    assert _levels(cur) == [level] * 4 and cur.eval_beta_max() == pytest.approx(beta)


def test_old_single_gate_state_keeps_its_beta_for_evaluation():
    cur = _cur(4, beta_step=0.04)  # the old run's beta 0.86 is no level's beta here
    cur.load_state_dict(OLD_STATE)
    assert _levels(cur) == [7] * 4 and cur.f_max.tolist() == [60.0] * 4 and int(cur.num_passes) == 7
    assert cur.eval_beta_max() == pytest.approx(0.86)
    cur.freeze()
    torch.testing.assert_close(cur.beta_max, torch.full((4,), 0.86))


def test_global_eval_beta_follows_the_level_after_an_old_state():
    """Training on from an old checkpoint: its beta stops describing the policy once the curriculum updates."""
    cur = _cur(35, mode="global", beta_step=0.04, final_steps=1)
    cur.load_state_dict(OLD_STATE)
    _finish(cur, [True] * 35)
    assert _levels(cur) == [8] * 35
    assert cur.eval_beta_max() == pytest.approx(0.68)


def test_state_trained_to_another_beta_floor_is_evaluated_at_it():
    """A checkpoint trained with --set curriculum.beta_min=0.7, loaded with the default floor (0.6, same levels)."""
    trained = _cur(4, beta_step=0.04, beta_min=0.7)
    trained.level.fill_(trained.top_level)
    cur = _cur(4, beta_step=0.04)
    assert cur.num_levels == trained.num_levels and cur.eval_beta_max() == pytest.approx(0.6)
    with pytest.warns(
        UserWarning,
        match=r"lowers beta 1 -> 0.7, this config's 1 -> 0.6: it is evaluated at "
        r"beta_max 0.7.*--set curriculum.beta_min=0.7",
    ):
        cur.load_state_dict(json.loads(json.dumps(trained.state_dict())))
    assert cur.eval_beta_max() == pytest.approx(0.7)
    cur.freeze()
    torch.testing.assert_close(cur.beta_max, torch.full((4,), 0.7))
    cur.unfreeze()
    _finish(cur, [True] * 4)  # training on: this config's levels again
    assert cur.eval_beta_max() == pytest.approx(0.6)


def test_state_of_the_same_curriculum_loads_without_a_warning():
    a = _cur(4, beta_step=0.04)
    a.level.fill_(a.top_level)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _cur(4, beta_step=0.04).load_state_dict(json.loads(json.dumps(a.state_dict())))


def _drive(cur, g, steps):
    """Random episodes with per-env resets; returns the trace of curriculum states."""
    trace = []
    for _ in range(steps):
        cur.record_head_height(1.22 + 0.12 * torch.rand(cur.num_envs, generator=g))
        done = torch.rand(cur.num_envs, generator=g) < 0.2
        cur.update(done)
        cur.reset_envs(done)
        trace.append(cur.state_dict())
    return trace


def test_global_state_dict_roundtrip_continues_identically():
    a = _cur(16, mode="global", final_steps=5)
    _drive(a, torch.Generator().manual_seed(3), 120)
    sd = a.state_dict()
    b = _cur(16, mode="global", final_steps=5)
    b.load_state_dict(json.loads(json.dumps(sd)))
    assert b.state_dict() == sd
    a.reset_envs(torch.ones(16, dtype=torch.bool))  # head buffers are per episode, not checkpointed
    ta, tb = (_drive(c, torch.Generator().manual_seed(9), 300) for c in (a, b))
    assert ta == tb and ta[-1]["num_passes"] > sd["num_passes"]  # the gate moved during the test


# ---- logging and the step path
def test_log_dict_keys_and_level_fractions():
    cur = _cur(8, final_steps=1, f_max_init=80.0)  # level 0: lanes 0..3, level 1 (F 60): lanes 0..5
    _finish(cur, [True] * 4 + [False] * 4)
    log = cur.log_dict()
    levels = {f"Curriculum_levels/level_{k:02d}" for k in range(cur.num_levels)}
    assert set(log) >= levels | {
        f"Curriculum/{k}"
        for k in (
            "f_max",
            "beta_max",
            "level_mean",
            "level_max",
            "top_level_fraction",
            "highest_lane_mean",
            "gate_success_rate",
        )
    }
    assert all(isinstance(v, torch.Tensor) and v.dim() == 0 and v.is_floating_point() for v in log.values())
    assert sum(float(log[k]) for k in levels) == pytest.approx(1.0)
    assert float(log["Curriculum_levels/level_01"]) == 0.5 and float(log["Curriculum/level_max"]) == 1.0
    assert float(log["Curriculum/highest_lane_mean"]) == 4.0 and float(log["Curriculum/f_max"]) == 70.0
    assert "Curriculum/window_fill" not in log
    assert {"Curriculum/window_fill", "Curriculum/window_pass_rate", "Curriculum/num_passes"} <= set(
        _cur(4, mode="global").log_dict()
    )


def test_gate_success_rate_is_since_the_last_log():
    cur = _cur(4, final_steps=1)
    _finish(cur, [True, False, False, False])
    _finish(cur, [True, True, False, True], done=[True, True, True, False])
    assert float(cur.log_dict()["Curriculum/gate_success_rate"]) == pytest.approx(3 / 7)
    assert float(cur.log_dict()["Curriculum/gate_success_rate"]) == 0.0  # nothing finished since
    _finish(cur, [True] * 4, done=[True, False, False, False])
    assert float(cur.log_dict()["Curriculum/gate_success_rate"]) == 1.0


@pytest.mark.parametrize("mode", ["per_env", "global"])
def test_step_path_does_not_sync(mode):
    n = 40
    cur = _cur(num_envs=n, window=5, mode=mode, final_condition_share=0.3)
    g = torch.Generator().manual_seed(0)
    with forbid_host_sync():
        for _ in range(60):
            cur.record_head_height(1.25 + 0.1 * torch.rand(n, generator=g))
            done = torch.rand(n, generator=g) < 0.1
            cur.count_final_condition_steps()
            cur.update(done, torch.rand(n, generator=g) < 0.9, passed=torch.rand(n, generator=g) < 0.05)
            cur.begin_episodes(done, generator=g)
            cur.reset_envs(done)
            cur.sample_lanes(n, generator=g)
            cur.unlocked_lanes()
            cur.log_dict()
            cur.episode_final_mean()
    assert int(cur.level.max()) > 0


# ---- probes of the final condition
def _probe_cur(n=4, share=1.0, **kw):
    return _cur(n, beta_step=0.04, final_steps=1, final_condition_share=share, **kw)


def _begin(cur, mask=None, generator=None):
    cur.begin_episodes(
        torch.ones(cur.num_envs, dtype=torch.bool) if mask is None else torch.as_tensor(mask), generator=generator
    )


def test_a_probe_runs_at_the_final_condition_once_its_env_has_passed_the_gate():
    cur = _probe_cur()
    top = cur.top_level
    _finish(cur, [True, True, False, False])
    _begin(cur)
    assert _levels(cur) == [1, 1, 0, 0] and cur.probe.tolist() == [True, True, False, False]
    assert cur.final_condition.tolist() == [True, True, False, False]
    assert cur.f_max.tolist() == [float(cur.f_of_level[top])] * 2 + [200.0] * 2
    torch.testing.assert_close(cur.beta_max, cur.beta_of_level[[top, top, 0, 0]])
    assert _lanes(cur, 0) == cur.lanes_of_level[top].nonzero().flatten().tolist() and _lanes(cur, 2) == [0]
    _finish(cur, [True, False, True, False])  # a pass on a probe goes to the top; a failure there moves nothing
    assert _levels(cur) == [top, 1, 1, 0]
    _begin(cur)
    assert cur.probe.tolist() == [False, True, True, False]  # no probe at the top, none before a first pass


def test_probes_are_drawn_for_the_reset_envs_at_their_share():
    cur = _probe_cur(n=4000, share=0.25)
    _finish(cur, [True] * 4000)
    g = torch.Generator().manual_seed(3)
    _begin(cur, generator=g)
    assert float(cur.probe.float().mean()) == pytest.approx(0.25, abs=0.03)
    before = cur.probe.clone()
    _begin(cur, [False] * 4000, generator=g)  # envs not being reset keep their episode's condition
    assert torch.equal(cur.probe, before)
    assert not _probe_cur(n=100, share=0.0).probe.any()


def test_final_condition_env_steps_count_the_top_level_and_the_probes():
    cur = _probe_cur()
    _finish(cur, [True, False, False, False])
    _begin(cur)
    cur.level[3] = cur.top_level
    cur.count_final_condition_steps()
    cur.count_final_condition_steps()
    assert int(cur.final_condition_env_steps) == 4  # envs 0 (a probe) and 3 (the top), two steps each
    log = cur.log_dict()
    assert float(log["Curriculum/final_condition_env_steps"]) == 4.0
    assert float(log["Curriculum/final_condition_fraction"]) == 0.5 and float(log["Curriculum/probe_fraction"]) == 0.25
    state = cur.state_dict()
    other = _probe_cur()
    other.load_state_dict(json.loads(json.dumps(state)))
    assert int(other.final_condition_env_steps) == 4 and not other.probe.any()
    assert torch.equal(other.passed_once, other.level > 0) and int(other.passed_once.sum()) == 2  # above level 0


def test_an_episode_ended_on_an_early_pass_counts_as_a_success():
    cur = _cur(2, final_steps=3)
    cur.record_head_height(_heights([True, True]))
    assert not cur.gate_passed().any()  # the gate needs a full window
    for _ in range(2):
        cur.record_head_height(_heights([True, False]))
    assert cur.gate_passed().tolist() == [True, False]
    assert cur.gate_passed(torch.tensor([False, True])).tolist() == [False, False]
    cur.record_head_height(_heights([False, False]))  # the step the episode ends on may dip below the gate
    cur.update(torch.tensor([True, True]), passed=torch.tensor([True, False]))
    assert _levels(cur) == [1, 0]


def test_global_gate_leaves_probe_episodes_out_of_its_window():
    cur = _probe_cur(n=4, mode="global", window=4)
    cur.probe.copy_(torch.tensor([True, True, False, False]))
    _finish(cur, [True] * 4)
    assert int(cur.window_count) == 2 and _levels(cur) == [0] * 4


def test_final_condition_share_must_be_a_fraction():
    with pytest.raises(ValueError, match="final_condition_share"):
        _cur(2, final_condition_share=1.5)
