"""How a `tentacle` command's process ends once its work is closed (no imports of the lab's modules)."""

from __future__ import annotations

import os
import sys
from pathlib import Path


def exit_command_now(subcommand: str, code: int) -> int:
    """``code``; when this process is the ``tentacle SUBCOMMAND`` command it ends here, at once.

    Why: a trial or recorder has closed everything it held by then (bag, ROS context), and on a loaded
    machine the interpreter's teardown (rclpy, numpy, the message libraries) took 0.5-2.8 s more: most of
    the time between a lost node and the trial's exit. A caller in its own process (the tests) gets the
    code back.
    """
    if Path(sys.argv[0]).name not in ("tentacle", "cli.py") or sys.argv[1:2] != [subcommand]:
        return code
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
