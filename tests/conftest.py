"""Shared test helpers: where the real mocap files are.

Two sets: the clips shipped with the project (the demo walk as BVH in ``replay/data``, the same trial
as ASF/AMC in ``tests/data/cmu``: CMU data, which may be redistributed), so ``make test`` runs from a
bare clone; and the full shared set in ``../shared/data`` (or ``KFM_DATA``), whose tests carry
``@needs_shared`` and are skipped, with the reason, when it is not there. CI has the shared set and
must run them: under ``CI`` a missing set is an error, not a skip.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck

#: liblsl's configuration for every test and every process a test starts (inherited): machine scope,
#: no IPv6, localhost the only known peer, so no LSL packet leaves the machine. Set before pylsl loads.
LSL_CONFIG = Path(__file__).resolve().parent / "lsl_api.cfg"
os.environ["LSLAPICFG"] = str(LSL_CONFIG)

#: ../shared/data beside the checkout (CI lays it there); KFM_DATA overrides.
DATA = Path(os.environ.get("KFM_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))

BVH_FILES = sorted((DATA / "bvh").glob("*.bvh"))
AMC_FILES = sorted((DATA / "asfamc").glob("*/*.amc"))
ALL_FILES = BVH_FILES + AMC_FILES
HAVE_SHARED = bool(BVH_FILES and AMC_FILES)

#: The shipped clips.
SHIPPED = Path(__file__).resolve().parent / "data" / "cmu"
CMU_ASF = SHIPPED / "16.asf"
CMU_AMC = SHIPPED / "16_15.amc"
#: The property tests' hypothesis settings: the same examples on every run, no deadline, no database.
HYPOTHESIS = {"deadline": None, "derandomize": True, "suppress_health_check": list(HealthCheck), "database": None}

needs_shared = pytest.mark.skipif(not HAVE_SHARED, reason=f"needs the shared mocap set at {DATA} (or KFM_DATA)")


def require_shared() -> None:
    """For fixtures (which cannot carry marks): skip the tests that use them without the shared set."""
    if not HAVE_SHARED:
        pytest.skip(f"needs the shared mocap set at {DATA} (or KFM_DATA)")


def pytest_sessionstart(session: pytest.Session) -> None:
    if os.environ.get("CI") and not HAVE_SHARED:
        raise pytest.UsageError(f"CI runs every test: no mocap data under {DATA} (../shared/data or KFM_DATA)")


def file_id(path: Path) -> str:
    return path.name


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:
    """One line for the skips, saying why and how to run them, instead of a line each."""
    skipped = terminalreporter.stats.get("skipped", [])
    shared = [r for r in skipped if "shared mocap set" in str(r.longrepr)]
    if shared:
        terminalreporter.write_line(
            f"{len(shared)} tests skipped, as expected without the shared mocap set: they need {DATA} "
            "(CMU, HDM05, Bandai Namco, LaFAN1 clips; the README's Data and credits says where each comes from); "
            "KFM_DATA=/path/to/data points elsewhere"
        )
    others = len(skipped) - len(shared)
    if others:
        terminalreporter.write_line(f"{others} more skipped: pytest -rs lists them with their reasons")
