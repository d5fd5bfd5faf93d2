"""Test session set-up: MuJoCo's GL backend must be chosen before anything imports mujoco."""

import pytest

from sts_gym.utils.render import GLBackendError, require_offscreen_gl, select_gl_backend

select_gl_backend()


@pytest.fixture
def offscreen_gl() -> str:
    """The offscreen GL backend of this session; a test that renders skips where there is none (CI installs
    libosmesa6, so it runs there)."""
    try:
        return require_offscreen_gl(instead="skipping the test")
    except GLBackendError as e:
        pytest.skip(str(e))
