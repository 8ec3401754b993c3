import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper"



def _find_shared() -> Path:
    """The read-only shared/ folder (paper, real Motive exports): $FTISS_SHARED, else beside the
    repository (as CI lays it out), else the workplace's /work/shared."""
    for cand in (os.environ.get("FTISS_SHARED"), ROOT.parent / "shared", "/work/shared"):
        if cand and (Path(cand) / "data" / "motive").is_dir():
            return Path(cand)
    return ROOT.parent / "shared"


SHARED = _find_shared()


@pytest.fixture
def paper_dir() -> Path:
    return PAPER


def free_port(host: str = "127.0.0.1") -> int:
    """A UDP port on loopback that nothing holds right now (for servers a test starts)."""
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((host, 0))
    port = s.getsockname()[1]
    s.close()
    return port
