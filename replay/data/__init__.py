"""Data shipped with the package: one small real clip for the demo."""

from pathlib import Path

__all__ = ["DEMO_CLIP"]

#: CMU subject 16 trial 15 (walk); attribution and terms in README.md beside it.
DEMO_CLIP = Path(__file__).with_name("cmu_16_15_mb75.bvh")
