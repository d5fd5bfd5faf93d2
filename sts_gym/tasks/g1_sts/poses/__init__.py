"""The IK pose library of seated starts and paired standing references (paper Sec. 2.2).

- ``library``: what the env needs at run time: read, validate and fingerprint a library file, sample on device.
- ``generator``: generate a library (multiprocessing over chunks, per-pose RNG streams) and write the .npz.
- ``worker``: one process's mink IK and MuJoCo validation of a candidate pose.
- ``randomise``: the lane-0 seat fit and the paper's randomised DOFs.

Nothing is imported here, so that the env's ``import sts_gym.tasks.g1_sts.poses.library`` pulls in no generator code.
"""
