"""The core stays pure: importing it pulls in none of the app's heavy dependencies."""

import subprocess
import sys


def test_core_imports_no_viser_mujoco_mink():
    code = (
        "import sys, tsvec_core; "
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('viser', 'mujoco', 'mink')); "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
