"""`make_sim`: the one place a simulator backend is chosen by name (the env layer and the evaluator use it)."""

from __future__ import annotations

import mujoco

from sts_gym.sim.interface import SimOptions, Simulator

# name -> what it is; the backends' modules are imported only when one is built (Warp is heavy to import).
BACKENDS: dict[str, str] = {
    "warp": "MuJoCo Warp, batched on the device (sts_gym.sim.warp.BatchedSim)",
    "mujoco": "MuJoCo's C simulator on CPU threads (sts_gym.sim.mujoco_c.MujocoCSim)",
}


def check_backend(backend: str) -> str:
    """`backend` if it is one of BACKENDS, else ValueError naming the known ones."""
    if backend not in BACKENDS:
        known = "; ".join(f"{name!r}: {what}" for name, what in BACKENDS.items())
        raise ValueError(f"unknown simulator backend {backend!r}; the known ones are {known}")
    return backend


def make_sim(
    backend: str, model: mujoco.MjModel, num_envs: int, device: str, options: SimOptions | None = None
) -> Simulator:
    """`num_envs` worlds of `model` on `device` (a torch device string) in the named backend (see BACKENDS)."""
    if check_backend(backend) == "warp":
        from sts_gym.sim.warp import BatchedSim

        return BatchedSim(model, num_envs, device, options)
    from sts_gym.sim.mujoco_c import MujocoCSim

    return MujocoCSim(model, num_envs, device, options)
