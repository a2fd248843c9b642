"""Where the real data of ``../shared/data`` is (``SIGMASLAM_SHARED`` overrides); tests that use it
skip cleanly when it is absent."""

from __future__ import annotations

import os
from pathlib import Path


def shared_root() -> Path:
    env = os.environ.get("SIGMASLAM_SHARED")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared"


def indoor_scans() -> Path | None:
    """The three real 3DTK scans, or None when they are not there."""
    folder = shared_root() / "data" / "3dtk-indoor"
    return folder if (folder / "scan000.3d").is_file() else None
