"""MuJoCo's warnings (a world gone NaN, a full contact arena) to the console only, not also to MUJOCO_LOG.TXT in
whatever folder a script runs from: imported by the modules of the package that simulate (the simulator room, the
pose library), so whichever comes first sets it for the process."""

import mujoco

_config = mujoco.MjLogConfig.get()
_config.logto_file = False
_config.set()
