import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper"
SHARED = Path(os.environ.get("FTISS_SHARED", ROOT.parent / "shared"))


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
