"""The batched simulator on Warp's CPU device: per-world fields, masked resets, PD saturation, overflow."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from sts_gym.sim import ContactBufferOverflow, SimOptions, geom_id
from sts_gym.sim.warp import BatchedSim, warp_device

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "resources" / "robots" / "g1" / "scene_sts.xml"
FIGURES = ROOT.parent / "shared" / "reference" / "g1_29dof_figures.json"


@pytest.fixture(scope="module")
def mjm() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(SCENE))


def _hold_pose(sim: BatchedSim) -> None:
    sim.ctrl.copy_(sim.qpos[:, 7:])


def test_model_matches_published_figures(mjm):
    assert mjm.nq == 36 and mjm.nv == 35 and mjm.nu == 29
    assert mjm.body_subtreemass[1] == pytest.approx(33.3411, abs=1e-3)
    d = mujoco.MjData(mjm)
    mujoco.mj_forward(mjm, d)
    assert d.site("head").xpos[2] == pytest.approx(1.3236, abs=1e-4)  # the paper's h_stand
    knee = mjm.actuator("left_knee")
    assert tuple(knee.forcerange) == (-139.0, 139.0)
    assert mjm.opt.timestep == pytest.approx(0.002)
    assert all(mjm.dof_armature[6:] > 0), "every joint needs motor armature for a stable PD at 2 ms"


@pytest.mark.skipif(not FIGURES.is_file(), reason="the published figures (../shared/reference) are not here")
def test_model_matches_the_figures_file(mjm):
    import json

    fig = json.loads(FIGURES.read_text())
    assert [mjm.joint(i).name for i in range(1, mjm.njnt)] == fig["joint_order"]
    assert mjm.body_subtreemass[1] == pytest.approx(fig["total_mass_kg"], abs=1e-3)
    for j in fig["joints"]:
        np.testing.assert_allclose(mjm.joint(j["name"]).range, j["range"], atol=1e-6)
        np.testing.assert_allclose(mjm.joint(j["name"]).axis, j["axis"], atol=1e-6)
    limits = fig["torque_limits_Nm_by_joint_kind"]
    for name in fig["joint_order"]:
        kind = name.removeprefix("left_").removeprefix("right_").removesuffix("_joint")
        assert mjm.actuator(name.removesuffix("_joint")).forcerange[1] == limits[kind]
    for b in fig["bodies"]:
        assert mjm.body(b["name"]).mass[0] == pytest.approx(b["inertial"]["mass"])


def test_pd_law_holds_at_a_substep(mjm):
    sim = BatchedSim(mjm, 2, "cpu", SimOptions(substeps=1))
    sim.step()  # some motion, so that qdot is not zero
    q, qd = sim.qpos[:, 7:].clone(), sim.qvel[:, 6:].clone()
    u = q + 0.01 * torch.linspace(-1, 1, 29)
    sim.ctrl.copy_(u)
    sim.step()
    kp = torch.as_tensor(mjm.actuator_gainprm[:, 0], dtype=torch.float32)
    kd = -torch.as_tensor(mjm.actuator_biasprm[:, 2], dtype=torch.float32)
    expected = kp * (u - q) - kd * qd  # small offsets: no joint saturates
    torch.testing.assert_close(sim.actuator_force, expected, atol=1e-3, rtol=1e-4)


def test_seat_height_is_a_per_world_field(mjm):
    sim = BatchedSim(mjm, 2, "cpu")
    seat = geom_id(mjm, "seat")
    half = float(mjm.geom_size[seat, 2])
    # Move the standing robot over the seat: a seat top below the floor touches nothing, one at 0.3 m the legs.
    qpos = sim.qpos.clone()
    qpos[:, 0] = -0.26
    sim.reset_worlds(torch.ones(2, dtype=torch.bool), qpos)
    tops = torch.tensor([-0.05, 0.30])
    pos = torch.stack([torch.full((2,), -0.26), torch.zeros(2), tops - half], dim=1)
    sim.set_static_geom_pos(seat, pos)
    _hold_pose(sim)
    sim.forward()
    pair = torch.zeros(mjm.ngeom, mjm.ngeom, dtype=torch.bool)
    pair[seat, :] = pair[:, seat] = True
    seat_contacts = sim.count_contacts(pair)
    assert seat_contacts[0] == 0 and seat_contacts[1] > 0
    assert torch.allclose(sim.geom_xpos[:, seat, 2], tops - half)


def test_masked_reset_leaves_other_worlds_untouched(mjm):
    sim = BatchedSim(mjm, 3, "cpu")
    _hold_pose(sim)
    sim.step()
    before = sim.qpos.clone(), sim.qvel.clone(), sim.qacc_warmstart.clone()
    mask = torch.tensor([False, True, False])
    new_qpos = sim.qpos.clone()
    new_qpos[:, 2] += 0.5
    sim.reset_worlds(mask, new_qpos)
    assert torch.equal(sim.qpos[[0, 2]], before[0][[0, 2]])
    assert torch.equal(sim.qvel[[0, 2]], before[1][[0, 2]])
    assert torch.equal(sim.qacc_warmstart[[0, 2]], before[2][[0, 2]])
    assert sim.qpos[1, 2] == pytest.approx(float(before[0][1, 2]) + 0.5)
    assert torch.count_nonzero(sim.qvel[1]) == 0 and torch.count_nonzero(sim.qacc_warmstart[1]) == 0


def test_pd_torque_saturates_at_the_real_limits(mjm):
    sim = BatchedSim(mjm, 1, "cpu")
    lim = torch.as_tensor(mjm.actuator_forcerange[:, 1], dtype=torch.float32)
    hi = torch.as_tensor(mjm.actuator_ctrlrange[:, 1], dtype=torch.float32)
    sim.ctrl.copy_(hi)  # targets far from the current angles: the PD asks for more than the motors give
    sim.step()
    force = sim.actuator_force[0]
    assert torch.all(force.abs() <= lim + 1e-4)
    assert (force.abs() > lim - 1e-3).sum() >= 10


def test_same_inputs_give_the_same_trajectory(mjm):
    runs = []
    for _ in range(2):
        sim = BatchedSim(mjm, 2, "cpu")
        _hold_pose(sim)
        for _ in range(3):
            sim.step()
        runs.append(sim.qpos.clone())
    assert torch.equal(runs[0], runs[1])
    assert torch.equal(runs[0][0], runs[0][1])


def test_overflow_is_reported_with_the_numbers_to_raise(mjm):
    sim = BatchedSim(mjm, 2, "cpu", SimOptions(nconmax=4, njmax=16))
    _hold_pose(sim)
    sim.step()
    with pytest.raises(ContactBufferOverflow, match=r"nconmax=4.*njmax=16"):
        sim.check_overflow()


def test_enough_buffer_is_silent(mjm):
    sim = BatchedSim(mjm, 2, "cpu")
    _hold_pose(sim)
    sim.step()
    sim.check_overflow()
    usage = sim.buffer_usage()
    assert 0 < usage["max_contacts_total"] < usage["contact_capacity_total"]


def test_bad_arguments(mjm):
    with pytest.raises(ValueError, match="nworld"):
        BatchedSim(mjm, 0, "cpu")
    with pytest.raises(ValueError, match="unsupported device"):
        warp_device("mps")
    assert warp_device("cuda") == "cuda:0" and warp_device("cpu") == "cpu"
    assert np.isfinite(mjm.geom_size).all()
