"""The layer contract (pyproject.toml ``[tool.importlinter]``): who may import whom, checked with import-linter.

schemas depend on nothing of ours; common on schemas; the functional services (and the executive level's shared
code) on schemas and common only; the simulator and the gateway may use the executive level; the offline tools,
launch and the CLI sit on top.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_the_import_layers_hold() -> None:
    lint_imports = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    assert lint_imports is not None, "import-linter is a dev dependency (uv.lock)"
    done = subprocess.run(
        [lint_imports, "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert "0 broken" in done.stdout and "2 kept" in done.stdout, done.stdout[-2000:]
