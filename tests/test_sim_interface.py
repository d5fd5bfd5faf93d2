"""The simulator room: both backends are `Simulator`s, `make_sim` builds them by name, the overflow bits mean the
same in both, and nothing under sts_gym/envs or sts_gym/sim imports the evaluation layer."""

from __future__ import annotations

import ast
import inspect
import re
import typing
from pathlib import Path

import mujoco
import pytest
import torch

from sts_gym.sim import BACKENDS, ContactBufferOverflow, Overflow, SimOptions, SimState, Simulator, make_sim
from sts_gym.sim.base import SimBase
from sts_gym.sim.mujoco_c import MujocoCSim
from sts_gym.sim.warp import BatchedSim

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "resources" / "robots" / "g1" / "scene_sts.xml"
CLASSES = {"warp": BatchedSim, "mujoco": MujocoCSim}


def protocol_members(proto: type) -> set[str]:
    """Every attribute and method a Protocol declares, its bases' included."""
    names: set[str] = set()
    for cls in proto.__mro__:
        if cls in (typing.Protocol, typing.Generic, object) or not getattr(cls, "_is_protocol", False):
            continue
        names |= set(getattr(cls, "__annotations__", {}))
        names |= {n for n, v in vars(cls).items() if callable(v) and not n.startswith("_")}
    return names


@pytest.fixture(scope="module")
def mjm() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(SCENE))


@pytest.fixture(scope="module", params=sorted(BACKENDS))
def sim(request, mjm):
    s = make_sim(request.param, mjm, 2, "cpu", SimOptions())
    yield request.param, s
    s.close()


def test_the_protocol_declares_everything_the_package_and_the_tests_use_of_a_sim():
    """Every name read off a sim (`<self or env>.sim.<name>`) in sts_gym/ and tests/ is declared, so no caller
    leans on one backend."""
    members = protocol_members(Simulator)
    pattern = re.compile(r"(?<![\w.])(?:self|env|envs\[\d\])\.sim\.([A-Za-z_]\w*)")
    used = {
        m
        for folder in ("sts_gym", "tests")
        for path in (ROOT / folder).rglob("*.py")
        for m in pattern.findall(path.read_text())
    }
    assert {"qpos", "sensordata", "step", "check_overflow", "buffer_usage", "close"} <= used
    assert used <= members, sorted(used - members)
    assert protocol_members(SimState) < members


def test_each_backend_is_a_simulator_with_every_declared_name(sim, mjm):
    backend, s = sim
    assert type(s) is CLASSES[backend] and isinstance(s, SimBase)
    assert isinstance(s, Simulator)
    for name in sorted(protocol_members(Simulator)):
        value = getattr(s, name)  # AttributeError names what is missing
        declared = Simulator.__annotations__.get(name) or SimState.__annotations__.get(name)
        if declared == "Tensor":
            assert isinstance(value, torch.Tensor) and value.shape[0] in (1, s.nworld, s.naconmax), name
            assert value.device == torch.device("cpu"), name
        elif declared is None:
            assert callable(value), name
    for name in ("step", "forward", "kinematics", "overflow_bits_seen", "close"):
        assert name in vars(CLASSES[backend]), f"{CLASSES[backend].__name__} does not define {name}"
    assert s.nworld == 2 and s.mjm is mjm and isinstance(s.opt, SimOptions)


def test_the_signatures_match_the_protocol():
    for cls in CLASSES.values():
        for name in protocol_members(Simulator):
            declared = getattr(Simulator, name, None)
            if not callable(declared):
                continue
            want = list(inspect.signature(declared).parameters)
            assert list(inspect.signature(getattr(cls, name)).parameters) == want, (cls.__name__, name)


def test_a_backend_that_misses_a_name_is_not_a_simulator(mjm):
    s = make_sim("mujoco", mjm, 2, "cpu")
    try:
        assert isinstance(s, Simulator)
        del s.sensordata
        assert not isinstance(s, Simulator)
    finally:
        s.close()


def test_make_sim_rejects_an_unknown_backend_naming_the_known_ones(mjm):
    with pytest.raises(ValueError, match=r"unknown simulator backend 'bullet'.*'warp'.*'mujoco'"):
        make_sim("bullet", mjm, 2, "cpu")
    assert set(BACKENDS) == {"warp", "mujoco"}


@pytest.mark.parametrize("backend", sorted(BACKENDS))
def test_a_full_contact_pool_raises_the_same_flags_in_both_backends(mjm, backend):
    """nconmax=1: the standing robot's foot contacts do not fit; both backends say CONTACT_POOL the same way."""
    s = make_sim(backend, mjm, 2, "cpu", SimOptions(nconmax=1))
    try:
        s.ctrl.copy_(s.qpos[:, 7:])
        s.step()
        bits = s.overflow_bits_seen()
        assert isinstance(bits, Overflow) and Overflow.CONTACT_POOL in bits
        assert s.buffer_usage()["overflow_bits"] == int(bits)
        assert s.overflow.dtype == torch.int32 and s.overflow.shape == (2,)
        with pytest.raises(ContactBufferOverflow, match=r"CONTACT_POOL.*nconmax=1"):
            s.check_overflow()
    finally:
        s.close()


@pytest.mark.parametrize("backend", sorted(BACKENDS))
def test_enough_buffer_raises_no_flag(mjm, backend):
    s = make_sim(backend, mjm, 2, "cpu")
    try:
        s.ctrl.copy_(s.qpos[:, 7:])
        s.step()
        assert s.overflow_bits_seen() == Overflow.NONE and not s.overflow.any()
        s.check_overflow()
    finally:
        s.close()


def test_neither_the_env_layer_nor_the_sim_room_imports_the_evaluation_layer():
    offenders = []
    for folder in ("envs", "sim"):
        for path in sorted((ROOT / "sts_gym" / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                names = (
                    [a.name for a in node.names]
                    if isinstance(node, ast.Import)
                    else ([node.module or ""] if isinstance(node, ast.ImportFrom) else [])
                )
                offenders += [f"{path.relative_to(ROOT)}: {n}" for n in names if n.startswith("sts_gym.eval")]
    assert not offenders, offenders
