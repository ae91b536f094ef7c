"""A design-pool request that holds its worker (importable by name in a spawned worker process)."""

import os
import time
from pathlib import Path
from typing import Any


def hold_until(_solver: Any, release: str) -> dict[str, int]:
    """Say it started (a file ``started`` beside ``release``), wait until ``release`` exists, return the pid."""
    (Path(release).parent / "started").touch()
    deadline = time.monotonic() + 60
    while not Path(release).exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    return {"pid": os.getpid()}
