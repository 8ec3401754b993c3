import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper"
SHARED = Path(os.environ.get("FTISS_SHARED", ROOT.parent / "shared"))


@pytest.fixture
def paper_dir() -> Path:
    return PAPER
