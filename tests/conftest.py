"""Shared test helpers: where the real mocap files are."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

#: ../shared/data beside the checkout (CI lays it there); KFM_DATA overrides.
DATA = Path(os.environ.get("KFM_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))

BVH_FILES = sorted((DATA / "bvh").glob("*.bvh"))
AMC_FILES = sorted((DATA / "asfamc").glob("*/*.amc"))
ALL_FILES = BVH_FILES + AMC_FILES


def pytest_sessionstart(session: pytest.Session) -> None:
    if not BVH_FILES or not AMC_FILES:
        raise pytest.UsageError(f"no mocap data under {DATA}: the tests need ../shared/data (or KFM_DATA)")


def file_id(path: Path) -> str:
    return path.name
