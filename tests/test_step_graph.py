"""What capturing the env step as one CUDA graph relies on, checked on the CPU (where torch cannot capture):

* the device part of the step changes no plain attribute (under capture it would change once);
* every object whose tensors the step rebinds is a state owner `StepGraph` keeps in place;
* keeping the state in place (`StateBinding.restore` after every step, as the graph does) changes no number of the
  trajectory and leaves every state tensor the one it was;
* what changes the graph's inputs between steps (a reset, an evaluation mode, a step observer) changes the signature
  it is checked against, so it is captured again;
* no host data enters the step (a Python list or array as an index, a boolean-mask index, a tensor made from host
  values or on the host, a value read back): on CUDA each is a copy or a sync, which a capture refuses;
* a capture that fails falls back to the eager step on a real env, whose owners include frozen dataclasses;
* on the CPU and on MuJoCo C the eager path is chosen, and joining a capture there is a clear error.
The GPU side (captured vs eager trajectories, speed) is `benchmark.py --check-capture`.
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

import sts_gym.tasks  # noqa: F401
from sts_gym.envs.base.step_graph import HostStateChangedInCapture, StateBinding, StepGraph, state_owners
from sts_gym.utils.cli import get_args
from sts_gym.utils.task_registry import task_registry

N = 6


def make_env(task: str, backend: str = "warp", capture: bool = True, off_terms_on: bool = False):
    """`off_terms_on`: every reward term the config turns off (weight 0) gets weight 1, so that the checks cover
    the terms a user may turn on."""
    cfg, _ = task_registry.get_cfgs(task)
    if off_terms_on:
        for term in vars(cfg.rewards.terms).values():
            if getattr(term, "weight", None) == 0.0:
                term.weight = 1.0
    cfg.env.log_interval = 4
    cfg.sim.backend, cfg.sim.capture_env_step = backend, capture
    cfg.env.episode_length_s = 0.1  # episodes end within a few steps: resets are part of every check
    cfg.seed = 3
    env, _ = task_registry.make_env(task, args=get_args(["--num_envs", str(N), "--device", "cpu"]), env_cfg=cfg)
    env.reset()
    return env


def actions(steps: int) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(5)
    return [torch.randn(N, 29, generator=g) for _ in range(steps)]


def step_kept_in_place(env, a: torch.Tensor):
    """One env.step whose device part is followed by `StateBinding.restore`, as inside the captured graph."""
    binding = StateBinding(state_owners(env), env.host_step_attributes)
    env.step_body(a)
    binding.restore()
    binding.check_host_unchanged()
    env.common_step_counter += 1
    env.host_step()
    return binding


@pytest.mark.parametrize("task", ["g1_sts", "g1_stand"])
def test_keeping_state_in_place_changes_no_number_and_no_tensor_identity(task):
    plain, kept = make_env(task), make_env(task)
    ends = 0
    for i, a in enumerate(actions(12)):
        torch.manual_seed(100 + i)  # the resets draw the same poses in both
        obs, rew, done, extras = plain.step(a)
        torch.manual_seed(100 + i)
        binding = step_kept_in_place(kept, a)
        assert all(getattr(o, k) is v for o, k, v in binding.tensors), "a state tensor was not kept in place"
        torch.testing.assert_close(kept.obs["policy"], obs["policy"], rtol=0, atol=0)
        torch.testing.assert_close(kept.obs["critic"], obs["critic"], rtol=0, atol=0)
        torch.testing.assert_close(kept.rew_buf, rew, rtol=0, atol=0)
        assert torch.equal(kept.reset_buf, done)
        assert kept.extras["log"].keys() == extras["log"].keys()
        for k, v in extras["log"].items():
            torch.testing.assert_close(kept.extras["log"][k], v, rtol=0, atol=0)
        ends += int(done.sum())
    assert ends > 0, "no episode ended: the resets were not checked"


@pytest.mark.parametrize("task", ["g1_sts", "g1_stand"])
def test_the_state_owners_hold_every_tensor_the_step_rebinds(task):
    """Walk far deeper than `state_owners` does, into any module: no object outside the owners rebinds a tensor."""
    env = make_env(task)
    env.step(actions(1)[0])
    owners = {id(o) for o in state_owners(env)}
    everything = state_owners(env, package="", depth=6)
    others = [o for o in everything if id(o) not in owners and not isinstance(o, torch.Tensor)]
    before = [(o, k, v) for o in others for k, v in vars(o).items() if isinstance(v, torch.Tensor)]
    for a in actions(5):
        env.step(a)
    moved = [f"{type(o).__name__}.{k}" for o, k, v in before if getattr(o, k, None) is not v]
    assert not moved, f"tensors rebound outside the state owners: {moved}"


def test_a_step_body_that_changes_a_plain_attribute_is_refused():
    env = make_env("g1_sts")
    binding = StateBinding(state_owners(env), env.host_step_attributes)
    env.step_body(actions(1)[0])
    env.common_step_counter += 1  # a host attribute: allowed
    binding.check_host_unchanged()
    env.curriculum.frozen = True
    with pytest.raises(HostStateChangedInCapture, match=r"AssistCurriculum\.frozen from False to True"):
        binding.check_host_unchanged()


class _Holder:
    def __init__(self):
        self.a = torch.zeros(3)
        self.b = self.a


def test_restore_copies_rebound_values_back_and_refuses_what_cannot_be_kept():
    h = _Holder()
    binding = StateBinding([h])
    h.a, h.b = torch.ones(3), torch.ones(3)
    with pytest.raises(RuntimeError, match=r"_Holder\.b shared its tensor with _Holder\.a"):
        binding.restore()

    h = _Holder()
    old_a = h.a
    binding = StateBinding([h])
    new = torch.full((3,), 2.0)
    h.a = h.b = new
    assert binding.restore() == ["_Holder.a", "_Holder.b"]
    assert h.a is old_a and h.b is old_a and torch.equal(old_a, new)

    binding = StateBinding([h])
    h.a = torch.zeros(4)
    with pytest.raises(RuntimeError, match=r"_Holder\.a was \(3,\) torch.float32 before the step and \(4,\)"):
        binding.restore()


def test_a_new_value_that_is_another_state_tensor_is_read_before_it_is_overwritten():
    class Swap:
        def __init__(self):
            self.x, self.y = torch.tensor([1.0]), torch.tensor([2.0])

    s = Swap()
    x, y = s.x, s.y
    binding = StateBinding([s])
    s.x, s.y = s.y, s.x
    binding.restore()
    assert s.x is x and s.y is y and float(x) == 2.0 and float(y) == 1.0


def test_what_changes_a_graphs_inputs_changes_its_signature():
    env = make_env("g1_sts")
    env.step(actions(1)[0])

    def signature():
        return StateBinding(state_owners(env), env.host_step_attributes).signature()

    env.step_graph = StepGraph(env.step_body, lambda: state_owners(env), env.sim.join_capture)
    first = signature()
    env.common_step_counter += 7  # the host part's counter does not count
    env.step_graph.eager_calls += 1  # nor the graph's own bookkeeping
    env.extras = {"log": {}}  # nor a new extras dict
    assert signature() == first
    env.reset()  # rebinds state tensors
    second = signature()
    assert second != first
    env.set_evaluation_mode(lanes=torch.zeros(N, dtype=torch.long))  # flags and a lane tensor
    assert signature() != second
    owners_before = len(state_owners(env))

    class Observer:
        def __init__(self):
            self.seen = torch.zeros(())

        def record(self, env):
            self.seen += 1

    third = signature()
    env.step_observers.append(Observer().record)
    assert len(state_owners(env)) == owners_before + 1 and signature() != third


class HostDataWatch:
    """Records, by file and line of sts_gym code, what would move data between host and device if the same code
    ran on CUDA: indexing with a Python sequence, an array or a boolean mask; a tensor made from host values
    (torch.tensor, as_tensor, from_numpy) or made without a device (on the host); a value read back (item, tolist,
    bool/int/float of a tensor, cpu, numpy, nonzero, masked_select, unique)."""

    FACTORIES = ("zeros", "ones", "empty", "full", "arange", "linspace", "eye", "rand", "randn", "randint")
    READS = ("item", "tolist", "__bool__", "__float__", "__int__", "cpu", "numpy", "nonzero", "masked_select", "unique")

    def __init__(self):
        self.sites: dict[str, str] = {}
        self._saved: list[tuple[object, str, object]] = []

    def _note(self, what: str) -> None:
        import traceback

        frames = [f for f in traceback.extract_stack()[:-2] if "/sts_gym/" in f.filename.replace("\\", "/")]
        if frames:
            f = frames[-1]
            self.sites.setdefault(f"{f.filename.rsplit('sts_gym', 1)[-1]}:{f.lineno}", f"{what}: {f.line}")

    def _patch(self, owner, name, make):
        original = getattr(owner, name)
        self._saved.append((owner, name, original))
        setattr(owner, name, make(original))

    @staticmethod
    def _host_index(index) -> bool:
        import numpy as np

        items = index if isinstance(index, tuple) else (index,)
        return any(
            isinstance(i, (list, tuple, np.ndarray)) or (isinstance(i, torch.Tensor) and i.dtype == torch.bool)
            for i in items
        )

    def __enter__(self):
        watch = self

        def indexing(original, what):
            def wrapped(t, index, *rest):
                if watch._host_index(index):
                    watch._note(what)
                return original(t, index, *rest)

            return wrapped

        def call(what, check=lambda args, kwargs: True):
            def make(original):
                def wrapped(*args, **kwargs):
                    if check(args, kwargs):
                        watch._note(what)
                    return original(*args, **kwargs)

                return wrapped

            return make

        self._patch(torch.Tensor, "__getitem__", lambda o: indexing(o, "index from the host"))
        self._patch(torch.Tensor, "__setitem__", lambda o: indexing(o, "index from the host"))
        for name in ("tensor", "as_tensor", "from_numpy"):
            self._patch(torch, name, call(f"torch.{name}"))
        for name in self.FACTORIES:
            self._patch(torch, name, call(f"torch.{name} without a device", lambda a, k: "device" not in k))
        for name in self.READS:
            self._patch(torch.Tensor, name, call(f"read back ({name})"))
        return self

    def __exit__(self, *exc):
        for owner, name, original in reversed(self._saved):
            setattr(owner, name, original)


@pytest.mark.parametrize("task, off_terms_on", [(t, False) for t in task_registry.task_names] + [("g1_sts", True)])
def test_no_host_data_enters_the_step(task, off_terms_on):
    """The device part of the step, resets and the evaluator's recorder included, on every registered task: a
    capture on CUDA refuses a host-to-device copy (the first GPU run of the captured step failed on
    `xquat[:, self.foot_bodies]` with a list of body ids) and any read back; and it reads none of the host part's
    attributes (the step counter), whose value a graph would keep from the capture."""
    from sts_gym.tasks.g1_stand.push_sweep import PUSH_OPTION, PushTrials
    from sts_gym.tasks.g1_sts.eval.trials import Protocol, TrialAccumulator

    env = make_env(task, off_terms_on=off_terms_on)
    env.set_evaluation_mode()
    env.reset()
    if PUSH_OPTION in env.evaluation_options:
        recorder = PushTrials(env)
    else:
        recorder = TrialAccumulator(env, Protocol(steps=10), trace_envs=torch.tensor([0, 2]))
    env.step_observers.append(recorder.record)
    steps = actions(10)
    env.step(steps[0])  # the first step runs eagerly before any capture (warm-up), and may set things up
    resets = []
    task_class = type(env)

    class ReadsWatched(task_class):  # the host part's attributes: a graph would bake in the value at capture
        def __getattribute__(self, name):
            if name in task_class.host_step_attributes:
                watch._note(f"reads the host attribute {name}")
            return super().__getattribute__(name)

    with HostDataWatch() as watch:
        env.__class__ = ReadsWatched
        try:
            for a in steps[1:]:
                env.step_body(a)
                resets.append(env.reset_buf.clone())
        finally:
            env.__class__ = task_class
    assert torch.stack(resets).any(), "no env reset in the watched steps: the reset path went unchecked"
    assert not watch.sites, "host data in the step:\n" + "\n".join(f"{k} {v}" for k, v in watch.sites.items())


@pytest.mark.parametrize("backend", ["warp", "mujoco"])
def test_on_the_cpu_and_on_mujoco_c_the_step_is_eager(backend):
    env = make_env("g1_sts", backend=backend, capture=True)
    assert env.step_graph is None and not env.sim.supports_step_capture
    with pytest.raises(RuntimeError, match="cannot join a CUDA graph capture|needs a CUDA device"):
        with env.sim.join_capture():
            pass


@pytest.mark.parametrize("task", ["g1_sts", "g1_stand"])
def test_the_evaluators_recorders_can_run_inside_the_captured_step(task):
    """The trial recorder (with traces) and the push-sweep recorder, as step observers: recording changes no plain
    attribute and, kept in place, records the same numbers as eagerly."""
    from sts_gym.tasks.g1_stand.push_sweep import PushTrials
    from sts_gym.tasks.g1_sts.eval.trials import Protocol, TrialAccumulator

    def recorder(env):
        if task == "g1_stand":
            return PushTrials(env)
        return TrialAccumulator(env, Protocol(steps=8), trace_envs=torch.tensor([0, 2]))

    envs, recorders = [make_env(task), make_env(task)], []
    for env in envs:
        env.set_evaluation_mode()
        torch.manual_seed(99)
        env.reset()
        recorders.append(recorder(env))
        env.step_observers.append(recorders[-1].record)
    plain, kept = envs
    for i, a in enumerate(actions(8)):
        torch.manual_seed(100 + i)
        plain.step(a)
        torch.manual_seed(100 + i)
        step_kept_in_place(kept, a)  # raises if recording changed a plain attribute
    rp, rk = recorders
    assert rp.t == rk.t == 8
    for name, v in vars(rp).items():
        if isinstance(v, torch.Tensor):
            assert torch.equal(v, getattr(rk, name)), name
    if task == "g1_sts":
        trace_p, trace_k = rp.stacked_trace(), rk.stacked_trace()
        assert trace_p.keys() == trace_k.keys() and trace_p["head_height"].shape == (8, 2)
        for k in trace_p:
            assert torch.equal(trace_p[k], trace_k[k]), k
        assert (trace_p["head_height"][1:] != trace_p["head_height"][:-1]).any(), "every row of the trace is one step"


class _Toy:
    def __init__(self):
        self.x = torch.zeros(2)
        self.flag = False


@pytest.fixture
def fake_cuda_capture(monkeypatch):
    """torch.cuda's capture calls as no-ops, so StepGraph's capture logic runs on the CPU (the body then runs
    for real while "recording", which a CUDA graph would not do)."""
    from contextlib import nullcontext

    monkeypatch.setattr(torch.cuda, "synchronize", lambda *a, **k: None)
    monkeypatch.setattr(torch.cuda, "CUDAGraph", lambda: SimpleNamespace(replay=lambda: None))
    monkeypatch.setattr(torch.cuda, "graph", lambda g, **kwargs: nullcontext())


def _failing_join():
    from contextlib import contextmanager

    @contextmanager
    def join():
        yield
        raise RuntimeError("Warp: this launch cannot be recorded")

    return join


def test_a_capture_that_fails_leaves_the_state_as_before_warns_and_steps_eagerly(fake_cuda_capture):
    toy, calls = _Toy(), []

    def body(a):
        calls.append(1)
        toy.x = toy.x + a

    x0 = toy.x
    graph = StepGraph(body, lambda: [toy], _failing_join(), warmup=1)
    graph(torch.ones(2))  # eager warm-up
    assert toy.x is not x0  # eager: rebound, as an eager step does
    x1 = toy.x
    with pytest.warns(RuntimeWarning, match="failed .*RuntimeError: Warp: this launch cannot be recorded.*eagerly"):
        graph(torch.ones(2))
    assert "cannot be recorded" in graph.failure and graph.graph is None and graph.captures == 0
    assert len(calls) == 3  # warm-up, the failed recording, the same step run eagerly
    graph(torch.ones(2))
    assert len(calls) == 4 and toy.x is not x1  # eager from then on


def test_a_failed_capture_of_a_real_env_falls_back_to_the_eager_step(fake_cuda_capture):
    """The env's owners include frozen dataclasses (the robot's mirror pairs): binding the state again after a
    failed capture must set only what the step rebound (the first GPU run died on `MirrorPair.left`)."""
    env = make_env("g1_sts", capture=False)
    assert any(
        getattr(type(o), "__dataclass_params__", None) and type(o).__dataclass_params__.frozen
        for o in state_owners(env)
    ), "no frozen dataclass among the owners: the test checks nothing"
    graph = StepGraph(env.step_body, lambda: state_owners(env), _failing_join(), warmup=1)
    steps = actions(3)
    graph(steps[0])
    with pytest.warns(RuntimeWarning, match="cannot be recorded"):
        graph(steps[1])
    assert graph.failure and graph.captures == 0
    before = env.episode_length_buf.clone()
    graph(steps[2])  # eager from now on
    assert not torch.equal(env.episode_length_buf, before)


def test_a_body_that_changes_host_state_is_an_error_at_capture(fake_cuda_capture):
    from contextlib import nullcontext

    toy = _Toy()

    def body(a):
        toy.x = toy.x + a
        toy.flag = not toy.flag

    graph = StepGraph(body, lambda: [toy], nullcontext, warmup=1)
    graph(torch.ones(2))
    with pytest.raises(HostStateChangedInCapture, match=r"_Toy\.flag from True to False"):
        graph(torch.ones(2))


def test_a_graph_is_captured_again_when_its_inputs_change_and_refused_when_they_always_do(fake_cuda_capture):
    from contextlib import nullcontext

    toy = _Toy()
    graph = StepGraph(lambda a: toy.x.add_(a), lambda: [toy], nullcontext, warmup=1, max_captures=3)
    graph(torch.ones(2))
    graph(torch.ones(2))
    assert graph.captures == 1
    graph(torch.ones(2))
    assert graph.captures == 1 and graph.replays == 2  # nothing changed: replayed
    toy.x = torch.zeros(2)  # rebound outside the step
    graph(torch.ones(2))
    assert graph.captures == 2 and graph.last_change == "attribute x"
    with pytest.raises(RuntimeError, match=r"captured 3 times .* keeps changing its inputs \(last: attribute x\)"):
        for _ in range(3):
            toy.x = torch.zeros(2)
            graph(torch.ones(2))


class _ReplayInPlace(StepGraph):
    """A CPU stand-in for a captured graph's memory: each "replay" runs the body, then leaves every result in the
    tensors of the first replay (state through StateBinding, the observations copied into one TensorDict), the
    way a CUDA graph overwrites its outputs. Python still runs each step, so only aliasing is emulated."""

    def __init__(self, env):
        super().__init__(
            env.step_body, lambda: state_owners(env), None, warmup=2, host_attributes=(*env.host_step_attributes, "obs")
        )
        self.env, self.obs = env, None

    def _capture(self, actions):
        self.static_actions = actions.detach().clone()
        self.binding = StateBinding(self.owners(), self.host_attributes)
        self.graph = SimpleNamespace(replay=self._replay)
        self.signature = self.binding.signature()
        self.captures += 1
        return True

    def _replay(self):
        binding = StateBinding(self.owners(), self.host_attributes)
        self.body(self.static_actions)
        binding.restore()
        binding.check_host_unchanged()
        if self.obs is None:
            self.obs = self.env.obs
        else:
            self.obs.update_(self.env.obs)
            self.env.obs = self.obs


def test_training_on_graph_outputs_overwritten_in_place_learns_the_same_policy():
    """rsl-rl keeps the observations it acted on while the env steps: a captured env must hand it copies (from
    step() and from get_observations(), which a second learn() call reads after capture)."""
    from sts_gym.utils.task_registry import task_registry as registry

    def train(in_place: bool):
        env = make_env("g1_sts", capture=False)
        if in_place:
            env.step_graph = _ReplayInPlace(env)
        _, train_cfg = registry.get_cfgs("g1_sts")
        train_cfg.runner.num_steps_per_env = 6
        torch.manual_seed(11)
        runner, _ = registry.make_alg_runner(
            env, args=get_args(["--device", "cpu", "--seed", "11"]), train_cfg=train_cfg, log_root=None
        )
        runner.learn(1)
        runner.learn(1)
        return env, runner.alg.actor.state_dict()

    env, in_place = train(True)
    assert env.step_graph.captures == 1 and env.step_graph.replays > 6
    _, eager = train(False)
    for k, v in eager.items():
        torch.testing.assert_close(in_place[k], v, rtol=0, atol=0, msg=k)


def test_evaluations_say_how_the_env_stepped():
    from sts_gym.eval.rollout import env_step_mode

    assert env_step_mode(SimpleNamespace(step_graph=None)) == "eager"
    assert env_step_mode(SimpleNamespace(step_graph=SimpleNamespace(failure="", captures=0))) == "eager"
    assert env_step_mode(SimpleNamespace(step_graph=SimpleNamespace(failure="", captures=1))) == "captured"
    failed = SimpleNamespace(step_graph=SimpleNamespace(failure="RuntimeError: no", captures=0))
    assert env_step_mode(failed) == "eager (capture failed: RuntimeError: no)"


def test_the_capture_agreement_check_starts_its_envs_alike():
    """benchmark.py --check-capture compares envs built from one seed; their resets draw from the global RNG, so
    reset one after another they start apart, and `reset_alike` is what makes the comparison like with like."""
    from sts_gym.scripts.benchmark import _make_env, reset_alike

    envs = [_make_env(4, "cpu", False, seed=7)[0] for _ in range(2)]
    for env in envs:
        env.reset()
    assert not torch.equal(envs[0].sim.qpos, envs[1].sim.qpos)
    reset_alike(envs, seed=7)
    assert torch.equal(envs[0].sim.qpos, envs[1].sim.qpos)
    a = torch.rand(4, envs[0].num_actions, generator=torch.Generator().manual_seed(1)) * 2 - 1
    (o0, r0, d0, _), (o1, r1, d1, _) = envs[0].step(a), envs[1].step(a)
    assert torch.equal(o0["policy"], o1["policy"]) and torch.equal(r0, r1) and torch.equal(d0, d1)
