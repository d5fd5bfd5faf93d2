import math

import pytest
import torch

from sts_gym.envs.mdp.metrics import (
    action_jitter,
    balanced_success,
    capture_point_inside_fraction,
    dof_jitter,
    energy,
    joint_safety,
    markdown_table,
    summarise,
    t_stand,
    torque_safety,
)

nan = math.nan


def _alive(T, lengths):
    return torch.arange(T)[:, None] < torch.tensor(lengths)[None, :]


def test_action_jitter_alternating():
    T, N, A = 4, 2, 3
    a = torch.zeros(T, N, A)
    a[:, :, 1] = torch.tensor([1.0, -1.0, 1.0, -1.0])[:, None]
    alive = _alive(T, [4, 2])
    # |1-0| + |-1-1| + |1+1| + |-1-1| = 7 over 4 steps; env 1 alive 2 steps: (1 + 2) / 2
    torch.testing.assert_close(action_jitter(a, alive), torch.tensor([1.75, 1.5]))


def test_dof_jitter_with_and_without_q_init():
    T = 3
    q = torch.tensor([0.0, 0.1, 0.2])[:, None, None].expand(T, 1, 2)  # two joints ramp 0.1/step
    alive = _alive(T, [3])
    # no q_init: two differences of 0.2 (L1 over 2 joints)
    torch.testing.assert_close(dof_jitter(q, alive), torch.tensor([0.2]))
    # q_init 0.5 on both joints: (1.0 + 0.2 + 0.2) / 3
    torch.testing.assert_close(dof_jitter(q, alive, torch.full((1, 2), 0.5)), torch.tensor([1.4 / 3]))
    # dead after step 1: only the 0->1 difference counts
    torch.testing.assert_close(dof_jitter(q, _alive(T, [2])), torch.tensor([0.2]))


def test_torque_and_joint_safety():
    T, N, J = 10, 2, 3
    tau = torch.full((T, N, J), 5.0)
    tau[4, 0, 2] = -12.0  # one violating step for env 0 (limit 10)
    tau[7, 1, 0] = 10.0  # exactly at the limit is safe
    limits = torch.tensor([10.0, 10.0, 10.0])
    alive = torch.ones(T, N, dtype=torch.bool)
    torch.testing.assert_close(torque_safety(tau, limits, alive), torch.tensor([0.9, 1.0]))
    # the violation after termination does not count
    torch.testing.assert_close(torque_safety(tau, limits, _alive(T, [4, 10])), torch.tensor([1.0, 1.0]))

    q = torch.zeros(T, N, J)
    q[2, 0, 1] = 1.5
    q[3, 0, 1] = -1.05
    lo, hi = torch.full((J,), -1.0), torch.full((J,), 1.0)
    torch.testing.assert_close(joint_safety(q, lo, hi, alive), torch.tensor([0.8, 1.0]))
    torch.testing.assert_close(joint_safety(q, lo, hi, alive, tol=0.1), torch.tensor([0.9, 1.0]))


def test_energy_constant_power():
    T, N, J = 300, 3, 2
    dt = 0.02
    tau = torch.full((T, N, J), 2.0)
    tau[:, 1] = -2.0  # negative work counts as |tau*qdot|
    qdot = torch.full((T, N, J), 3.0)
    alive = _alive(T, [300, 300, 100])
    # 2 joints * 6 W * 0.02 s * 200 steps = 48 J; env 2 alive for 100 steps -> 24 J
    torch.testing.assert_close(energy(tau, qdot, dt, 200, alive), torch.tensor([48.0, 48.0, 24.0]))
    # window longer than the trajectory
    torch.testing.assert_close(energy(tau[:50], qdot[:50], dt, 200, alive[:50]), torch.full((3,), 12.0))


def test_t_stand_ramp():
    T, dt = 100, 0.02
    t = torch.arange(T, dtype=torch.float32)
    head = torch.stack([1.0 + 0.01 * t, torch.full((T,), 1.0), torch.full((T,), 1.3)], dim=1)
    got = t_stand(head, 1.2706, dt)
    # ramp: 1.27 at t=27 < gate, 1.28 at t=28 -> (28 + 1) * 0.02 s
    torch.testing.assert_close(got[[0, 2]], torch.tensor([29 * dt, dt]))
    assert math.isnan(float(got[1]))
    # with alive: reaching only after termination does not count
    assert math.isnan(float(t_stand(head, 1.2706, dt, alive=_alive(T, [20, 100, 100]))[0]))


def test_balanced_success_split():
    T, F, N = 120, 50, 6
    head = torch.full((T, N), 1.30)
    vel = torch.zeros(T, N, 2)
    tilt = torch.full((T, N), 0.1)
    term = torch.zeros(N, dtype=torch.bool)
    term[1] = True  # fell before the timeout
    head[100, 2] = 1.25  # head dips below the gate inside the final window
    vel[119, 3] = torch.tensor([0.12, 0.12])  # speed 0.17 >= 0.15 at the last step
    tilt[80, 4] = -0.45  # |tilt| too large inside the window
    head[60, 5] = 1.0  # a dip before the final window is fine
    vel[10, 5] = torch.tensor([1.0, 0.0])
    got = balanced_success(head, vel, tilt, term, gate=1.2706, final_steps=F)
    assert got.tolist() == [True, False, False, False, False, True]


def test_capture_inside_fraction():
    inside = torch.tensor([[True, True], [False, True], [True, False], [True, True]])
    alive = _alive(4, [4, 2])
    torch.testing.assert_close(capture_point_inside_fraction(inside, alive), torch.tensor([0.75, 1.0]))


def test_summarise_exclusion_and_lane_average():
    # lane 0: 4 trials (trial 3 fell); lane 1: 2 trials; lane 2: none
    lane = torch.tensor([0, 0, 0, 0, 1, 1])
    term = torch.tensor([False, False, False, True, False, False])
    succ = torch.tensor([True, True, True, False, True, False])
    per_trial = {
        "action_jitter": torch.tensor([1.0, 2.0, 3.0, 100.0, 4.0, 6.0]),
        "energy_J": torch.tensor([10.0, 20.0, 30.0, 1000.0, 50.0, 70.0]),
        "t_stand_s": torch.tensor([3.0, nan, 4.0, nan, nan, nan]),
    }
    out = summarise(per_trial, lane, term, succ, num_lanes=3)
    l0, l1, l2 = out["lanes"]["0"], out["lanes"]["1"], out["lanes"]["2"]
    assert l0["success_pct"] == pytest.approx(75.0) and l0["fall_pct"] == pytest.approx(25.0)
    assert l0["action_jitter"] == pytest.approx(2.0)  # the fallen trial's 100 is excluded
    assert l0["energy_J"] == pytest.approx(20.0)
    assert l0["t_stand_s"] == pytest.approx(3.5)  # NaN ignored
    assert l0["n_trials"] == 4
    assert l1["success_pct"] == pytest.approx(50.0) and l1["fall_pct"] == 0.0
    assert l1["action_jitter"] == pytest.approx(5.0)
    assert math.isnan(l1["t_stand_s"])
    assert math.isnan(l1["S_tau"])  # metric not supplied
    assert l2["n_trials"] == 0 and math.isnan(l2["success_pct"])
    ov = out["overall"]
    # mean of per-lane figures (pooled success would be 4/6 = 66.7 %); empty lane 2 ignored
    assert ov["success_pct"] == pytest.approx(62.5)
    assert ov["fall_pct"] == pytest.approx(12.5)
    assert ov["action_jitter"] == pytest.approx(3.5)
    assert ov["energy_J"] == pytest.approx(40.0)
    assert ov["t_stand_s"] == pytest.approx(3.5)
    assert all(isinstance(v, float) for v in ov.values())


def test_summarise_reports_extra_per_trial_flags_as_lane_percentages():
    lane = torch.tensor([0, 0, 0, 0, 1, 1])
    no = torch.zeros(6, dtype=torch.bool)
    released = torch.tensor([True, False, False, False, True, True])
    out = summarise({}, lane, no, no, num_lanes=3, percentages={"released_pct": released})
    assert out["lanes"]["0"]["released_pct"] == pytest.approx(25.0)
    assert out["lanes"]["1"]["released_pct"] == pytest.approx(100.0)
    assert math.isnan(out["lanes"]["2"]["released_pct"])
    assert out["overall"]["released_pct"] == pytest.approx(62.5)  # the mean of the lanes that have trials


def test_markdown_table():
    full = {
        "success_pct": 97.75,
        "fall_pct": 2.25,
        "action_jitter": 1.535,
        "dof_jitter": 0.105,
        "S_tau": 1.0,
        "S_q": 0.963,
        "energy_J": 115.6,
        "t_stand_s": 3.547,
    }
    off = dict(full, success_pct=0.0, t_stand_s=nan)
    md = markdown_table({"Full": full, "Rise-frac-off": {"overall": off}})
    lines = md.splitlines()
    assert lines[0] == (
        "| Run | Success (%) | Fall (%) | Act. jit. | DoF jit. | S_tau | S_q | Energy (J) | t_stand (s) |"
    )
    assert lines[2] == "| Full | 97.8 | 2.2 | 1.535 | 0.105 | 1.00 | 0.963 | 115.6 | 3.55 |"
    assert lines[3].startswith("| Rise-frac-off | 0.0 |") and lines[3].endswith("| N/A |")
