"""DDS settings every process of the lab applies before ``rclpy.init``.

Discovery stays on this host unless the caller says otherwise, and Fast DDS loads the profile shipped
in ``config/fastdds.xml`` (transport settings for camera frames across processes).
"""

from __future__ import annotations

import os

from tentacle_core.config import CONFIG_DIR

FASTDDS_PROFILE = CONFIG_DIR / "fastdds.xml"


def configure_environment(environ: dict[str, str] | None = None) -> dict[str, str]:
    """Set the DDS environment variables (in ``os.environ`` unless ``environ`` is given).

    Values already set by the user win: a lab that spans machines sets its own discovery range.
    Returns the mapping that was updated.
    """
    env = os.environ if environ is None else environ
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if FASTDDS_PROFILE.is_file():
        env.setdefault("FASTDDS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))
    return env
