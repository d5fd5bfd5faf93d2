"""Progress bars (tqdm) of the long-running scripts: on a terminal only, unless asked for or switched off."""

from __future__ import annotations

import sys
from typing import Any

from tqdm import tqdm


def stdout_is_terminal() -> bool:
    return sys.stdout.isatty()


def progress_bar(total: int, desc: str, unit: str, show: bool | None = None, **tqdm_kwargs: Any) -> tqdm:
    """A tqdm bar on stderr. ``show``: None = only when stdout is a terminal (so logs and pipes get none),
    True / False = always / never."""
    visible = stdout_is_terminal() if show is None else show
    return tqdm(total=total, desc=desc, unit=unit, disable=not visible, dynamic_ncols=True, **tqdm_kwargs)
