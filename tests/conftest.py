"""Test session set-up: MuJoCo's GL backend must be chosen before anything imports mujoco."""

from sts_gym.utils.render import select_gl_backend

select_gl_backend()
