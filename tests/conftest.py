"""Shared pytest fixtures."""

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def realdata_dir() -> Path:
    """The shared real-data folder ``../shared/realdata`` beside the repository, or skip."""
    path = Path(__file__).resolve().parents[2] / "shared" / "realdata"
    if not path.is_dir():
        pytest.skip(f"{path} absent: real-data oracles need ../shared/realdata beside the "
                    "repository")
    return path
