"""The env's device-side step body as one CUDA graph, replayed each control step (torch and Warp in one capture).

A captured graph replays the kernels it recorded, on the tensors it recorded. Two things in an eager step would
break that, and this module handles both:

* **Rebound state.** The step writes much of its state by rebinding (`self.lane = torch.where(...)`); a graph would
  keep writing the new tensors of the capture while the next replay reads the old ones. `StateBinding` records
  every tensor attribute of the state owners before the body and, at its end, copies each rebound attribute's new
  value into the tensor it replaced and binds the old one again, inside the graph. After each step every state
  tensor is the one it was before it: what the graph reads next time is what the step wrote.
* **Host state.** Python runs once, at capture. The body must not change plain attributes (counters, flags):
  `StateBinding.check_host_unchanged` fails loudly at capture if it did. Host-side work (step counters, logging,
  overflow checks) runs outside the graph, in `BaseTask.step`.

`StepGraph` captures after `warmup` eager steps (kernels compiled, lazy buffers made) and captures again when the
state owners' tensors or plain attributes changed between steps (a reset, an evaluation mode set), because the old
graph would read tensors no one writes any more.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import Any

import torch
from torch import Tensor

from sts_gym.sim.interface import STEP_CAPTURE_MODE

_PLAIN = (bool, int, float, str, type(None))
_MISSING = object()


class HostStateChangedInCapture(RuntimeError):
    """The step body changed a plain (host) attribute: under capture it would change once, not every step."""


class StateBinding:
    """The tensor and plain attributes of some objects, recorded so a step can be made to keep them in place."""

    def __init__(self, owners: Iterable[Any], host_attributes: Iterable[str] = ()):
        self.owners = list(owners)
        self.host_attributes = frozenset(host_attributes)  # plain attributes the host part of a step changes
        self.tensors = [(o, k, v) for o in self.owners for k, v in vars(o).items() if isinstance(v, Tensor)]
        self.plain = self._plain_values()

    def _plain_values(self) -> list[tuple[int, str, Any]]:
        return [
            (id(o), k, v)
            for o in self.owners
            for k, v in vars(o).items()
            if isinstance(v, _PLAIN) and k not in self.host_attributes
        ]

    def signature(self) -> tuple:
        """What a graph captured now depends on (`signature` of the owners)."""
        return signature(self.owners, self.host_attributes)

    def restore(self) -> list[str]:
        """Copy each rebound attribute's value into the tensor recorded for it and bind that tensor again.

        Returns the rebound attributes ("Type.name"). Raises if one changed shape or dtype, or if two attributes
        that shared a tensor before now hold different ones (they cannot both be kept in place).
        """
        recorded = {id(v) for _, _, v in self.tensors}
        moves: dict[int, tuple[Tensor, Tensor, str]] = {}
        rebound: list[str] = []
        for owner, name, old in self.tensors:
            new = getattr(owner, name)
            label = f"{type(owner).__name__}.{name}"
            if new is old:
                continue
            if not isinstance(new, Tensor) or new.shape != old.shape or new.dtype != old.dtype:
                got = f"{tuple(new.shape)} {new.dtype}" if isinstance(new, Tensor) else type(new).__name__
                raise RuntimeError(
                    f"{label} was {tuple(old.shape)} {old.dtype} before the step and {got} after it: "
                    "step state must keep its shape and dtype"
                )
            if id(old) in moves and moves[id(old)][1] is not new:
                raise RuntimeError(
                    f"{label} shared its tensor with {moves[id(old)][2]} before the step and holds "
                    "another one after it: bind a copy to one of them"
                )
            moves[id(old)] = (old, new, label)
            rebound.append(label)
        # A new value that is itself a recorded tensor is read before anything is copied into it.
        sources = {key: (new.clone() if id(new) in recorded else new) for key, (_, new, _) in moves.items()}
        for key, (old, _, _) in moves.items():
            old.copy_(sources[key])
        for owner, name, old in self.tensors:
            if id(old) in moves:
                setattr(owner, name, old)
        return rebound

    def rebind(self) -> None:
        """Bind every recorded tensor and plain value again, copying nothing: after a capture that failed, of which
        nothing ran, the recorded tensors still hold the state before the step."""
        for owner, name, old in self.tensors:
            if getattr(owner, name) is not old:  # only what moved: an owner may be a frozen dataclass
                setattr(owner, name, old)
        by_id = {id(o): o for o in self.owners}
        for i, k, v in self.plain:
            if getattr(by_id[i], k, _MISSING) is not v:
                setattr(by_id[i], k, v)

    def check_host_unchanged(self) -> None:
        """Raise HostStateChangedInCapture if the body changed a plain attribute of an owner (or added one)."""
        before = {(i, k): v for i, k, v in self.plain}
        for i, k, v in self._plain_values():
            if (i, k) not in before or before[(i, k)] != v:
                owner = next(o for o in self.owners if id(o) == i)
                was = before.get((i, k), "<unset>")
                raise HostStateChangedInCapture(
                    f"the env step body changed {type(owner).__name__}.{k} from {was!r} to {v!r}; in a CUDA graph it "
                    "would change once, at capture: move it to the host part of the step (BaseTask.step) or make it "
                    "a device tensor"
                )


def _token(value: Any) -> Any:
    if isinstance(value, _PLAIN):
        return value
    if isinstance(value, (list, tuple)):
        return tuple(id(v) for v in value)
    if isinstance(value, dict):
        return tuple((k, id(v)) for k, v in value.items())
    return id(value)


def signature(owners: Iterable[Any], host_attributes: Iterable[str] = ()) -> tuple:
    """What a graph captured over `owners` depends on, as they hold it now: the value of each plain attribute and
    the identity of every other one (a tensor, an object, the items of a list or dict), but `host_attributes`."""
    skip = frozenset(host_attributes)
    return tuple((k, _token(v)) for o in owners for k, v in vars(o).items() if k not in skip)


def state_owners(root: Any, package: str = "sts_gym", depth: int = 3) -> list[Any]:
    """The objects whose tensors a step may rebind: `root`, every object of `package` reachable from it through
    attributes, lists, tuples and dict values (up to `depth` hops), and the object of every bound method found on the
    way, of any package (a step observer such as the evaluator's recorder). A plain function's state is not seen, nor
    the graph's own bookkeeping."""
    seen: dict[int, Any] = {}

    def visit(obj: Any, d: int, any_package: bool = False) -> None:
        if isinstance(obj, (list, tuple)):
            for item in obj:
                visit(item, d)
            return
        if isinstance(obj, dict):
            for item in obj.values():
                visit(item, d)
            return
        if callable(obj) and hasattr(obj, "__self__"):
            visit(obj.__self__, d, any_package=True)
            return
        if id(obj) in seen or not hasattr(obj, "__dict__") or isinstance(obj, (type, StepGraph, StateBinding)):
            return
        if not (any_package or type(obj).__module__.startswith(package)):
            return
        seen[id(obj)] = obj
        if d < depth:
            for value in vars(obj).values():
                visit(value, d + 1)

    visit(root, 0)
    return list(seen.values())


class StepGraph:
    """Runs `body(actions)` eagerly for `warmup` calls, then as one captured CUDA graph.

    `owners()` lists the objects whose state the body keeps; `join_capture()` is the simulator's context manager
    that puts its kernels into torch's open capture; `host_attributes` are the owners' attributes the host part of a
    step changes (not inputs of the graph). The caller reads results from the owners' tensors. Before each replay the
    owners' `signature` is compared with the one at capture; when it changed, the step is captured again, and a
    graph captured again and again (`max_captures`) is an error naming what keeps changing.

    A capture that fails (a CUDA or Warp error while recording) leaves the state as before the step, warns with the
    error and steps eagerly from then on (`failure` says why); a body that changed host state is an error.
    """

    def __init__(
        self,
        body: Callable[[Tensor], None],
        owners: Callable[[], list[Any]],
        join_capture: Callable,
        warmup: int = 3,
        host_attributes: Iterable[str] = (),
        max_captures: int = 50,
    ):
        if warmup < 1:
            raise ValueError(f"warmup must be >= 1 eager step before capture (kernels compile there), got {warmup}")
        self.body, self.owners, self.join_capture, self.warmup = body, owners, join_capture, warmup
        self.host_attributes = tuple(host_attributes)
        self.max_captures = max_captures
        self.graph: torch.cuda.CUDAGraph | None = None
        self.binding: StateBinding | None = None
        self.static_actions: Tensor | None = None
        self.signature: tuple = ()
        self.eager_calls = 0
        self.captures = 0
        self.replays = 0
        self.rebound: list[str] = []  # the attributes the last capture keeps in place ("Type.name")
        self.last_change = ""  # what made the last capture necessary
        self.failure = ""  # why capturing failed, after which every step is eager

    def invalidate(self) -> None:
        """Drop the graph: the next call captures again (after what changed outside the step)."""
        self.graph, self.binding = None, None

    def __call__(self, actions: Tensor) -> None:
        if self.failure:
            self.body(actions)
            return
        if self.graph is not None:
            if actions.shape == self.static_actions.shape and self.binding.signature() == self.signature:
                self.static_actions.copy_(actions)
                self.graph.replay()
                self.replays += 1
                return
            self.last_change = self._what_changed(actions)
            self.invalidate()
        if self.eager_calls < self.warmup:
            self.eager_calls += 1
            self.body(actions)
            return
        if self.captures >= self.max_captures:
            raise RuntimeError(
                f"the env step was captured {self.captures} times in {self.replays} replays: something "
                f"outside the step keeps changing its inputs (last: {self.last_change})"
            )
        if not self._capture(actions):
            self.body(actions)
            return
        self.graph.replay()
        self.replays += 1

    def _what_changed(self, actions: Tensor) -> str:
        if actions.shape != self.static_actions.shape:
            return f"actions {tuple(self.static_actions.shape)} -> {tuple(actions.shape)}"
        now = dict(enumerate(self.binding.signature()))
        for i, (name, token) in enumerate(self.signature):
            if now.get(i) != (name, token):
                return f"attribute {name}"
        return "attributes added"

    def _capture(self, actions: Tensor) -> bool:
        """Record the body into a new graph; False (state as before, a warning) if recording failed."""
        torch.cuda.synchronize()
        self.static_actions = actions.detach().clone()
        binding = StateBinding(self.owners(), self.host_attributes)
        graph = torch.cuda.CUDAGraph()
        try:
            with torch.cuda.graph(graph, capture_error_mode=STEP_CAPTURE_MODE), self.join_capture():
                self.body(self.static_actions)
                self.rebound = binding.restore()
        except Exception as error:  # any failure to record: the eager step is still right
            binding.rebind()
            self.failure = f"{type(error).__name__}: {error}"
            warnings.warn(
                f"capturing the env step as a CUDA graph failed ({self.failure}); every step runs eagerly "
                "from now on (set cfg.sim.capture_env_step = False to skip the attempt)",
                RuntimeWarning,
                stacklevel=3,
            )
            return False
        binding.check_host_unchanged()
        self.graph, self.binding, self.signature = graph, binding, binding.signature()
        self.captures += 1
        return True


@contextmanager
def eager_step(env: Any) -> Iterator[None]:
    """Within the block `env.step` runs eagerly (a benchmark's eager line, debugging); the captured graph is set
    aside, and captured again after, since the eager steps rebind its inputs."""
    graph, env.step_graph = env.step_graph, None
    try:
        yield
    finally:
        env.step_graph = graph
