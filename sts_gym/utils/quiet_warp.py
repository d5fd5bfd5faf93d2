"""Warp with its start-up banner and module-load lines off: `from sts_gym.utils.quiet_warp import wp`, in every
module of the package that uses Warp, so whichever is imported first sets it (warnings still show)."""

import warp as wp

wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING

__all__ = ["wp"]
