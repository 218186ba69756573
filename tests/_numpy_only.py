"""Run a snippet in a fresh interpreter that cannot import torch, warp, newton, mujoco or onnxruntime: what the
robot's runtime (balance.deploy with numpy) must work with. Shared by tests/test_deploy.py and
tests/test_export_recurrent.py."""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BLOCKED = ("warp", "torch", "newton", "mujoco", "onnxruntime")
_PREAMBLE = f"""
import json, sys
BLOCKED = {set(BLOCKED)!r}

class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError("blocked: " + name)
        return None

sys.meta_path.insert(0, Block())
"""


def run_numpy_only(body: str, cwd: Path) -> dict:
    """Run ``body`` (it prints one JSON object) after the import blocker, in ``cwd`` with the repository on the path;
    returns the object with ``loaded``: the blocked modules that were imported all the same (expected: none)."""
    code = (
        _PREAMBLE
        + textwrap.dedent(body)
        + "\nprint(json.dumps({**RESULT, 'loaded': sorted(m for m in BLOCKED if m in sys.modules)}))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])
