"""Test-wide settings: every pytest run gets its own ROS domain and keeps DDS on this host."""

import os

# A domain of our own (1..100) so that parallel runs on one machine never cross-talk.
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from tentacle_lab.dds import configure_environment  # noqa: E402

configure_environment()
