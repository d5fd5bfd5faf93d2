import re
from pathlib import Path

from setuptools import find_packages, setup


def package_version() -> str:
    """sts_gym.__version__, read from the file (importing the package here would need its dependencies)."""
    text = (Path(__file__).resolve().parent / "sts_gym" / "__init__.py").read_text()
    return re.search(r'^__version__ = "([^"]+)"', text, re.MULTILINE).group(1)


setup(
    name="sts_gym",
    version=package_version(),
    description="Isaac-free legged_gym-style humanoid whole-body skills on MuJoCo Warp + rsl-rl (G1 sit-to-stand)",
    packages=find_packages(include=["sts_gym", "sts_gym.*"]),
    python_requires=">=3.10",
    install_requires=[
        # torch is not pinned here on purpose: install the build you want first (CPU: torch==2.13.0).
        "torch>=2.4",
        "numpy>=1.26",
        "mujoco==4.0.0",
        "mujoco-warp==4.0.0",
        "warp-lang==1.19.0",
        "rsl-rl-lib==5.5.1",
        "tensordict",
        "mink==1.3.0",
        "daqp==0.11.0",  # the QP solver mink uses in the pose-library generator
        "tensorboard",
        "matplotlib",
        "imageio",
        "imageio-ffmpeg",
        "onnx",
        "onnxscript",
        "tqdm",
    ],
    extras_require={"test": ["pytest", "ruff==0.17.8"]},  # .ci/run lints with this ruff
)
