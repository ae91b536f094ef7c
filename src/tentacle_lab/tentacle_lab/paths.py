"""Where the repository and its config folder are (packages are installed editable from src/)."""

from pathlib import Path

#: src/tentacle_lab/tentacle_lab/paths.py -> the repository root
REPO_ROOT = Path(__file__).resolve().parents[3]
CONFIG_DIR = REPO_ROOT / "config"
