"""One version: setup.py's is sts_gym.__version__, and CHANGELOG.md has a section for it."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import sts_gym

ROOT = Path(sts_gym.STS_GYM_ROOT)


def test_setup_py_takes_the_package_version():
    out = subprocess.run(
        [sys.executable, "setup.py", "--version"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    assert out.strip().splitlines()[-1] == sts_gym.__version__


def test_the_changelog_has_a_section_for_the_version():
    headings = re.findall(r"^## \[([^\]]+)\]", (ROOT / "CHANGELOG.md").read_text(), re.MULTILINE)
    assert headings[0] == "Unreleased", "the changelog starts with an Unreleased section"
    assert sts_gym.__version__ in headings, f"CHANGELOG.md has no section for {sts_gym.__version__}: {headings}"
