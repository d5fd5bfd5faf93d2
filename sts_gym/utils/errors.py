"""The base class of the errors a script reports as one line (``error: ...``, exit code 2) instead of a traceback.

Imports nothing, so any module can subclass it without pulling in MuJoCo, Warp or torch.
"""

from __future__ import annotations


class UserError(Exception):
    """Something the user can fix (a flag, an input file, a missing library); the message is one line that names
    what is wrong and how to fix it."""
