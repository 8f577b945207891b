"""The web viewer of ``--rerun serve`` in a real browser: headless Chromium (Debian's ``chromium``,
which CI installs) loads the page, the viewer connects to the gRPC server, and the performer is drawn."""

from __future__ import annotations

import re

import pytest
from browser import CHROMIUM
from screenshots import INKED, performer_ink, served_counts, serving_demo, web_viewer_shot

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium here (CI installs Debian's chromium)"),
]


def test_the_served_demo_opens_in_chromium_connects_and_draws_the_performer(tmp_path):
    from stream.view.viewer import web_viewer_url

    with serving_demo() as (url, said):
        served = re.search(r"serving (rerun\+http://127\.0\.0\.1:\d+/proxy)", said).group(1)
        port = int(re.search(r"web viewer at http://127\.0\.0\.1:(\d+)/", said).group(1))
        assert url == web_viewer_url(port, served)  # quoted, dark theme
        frames = int(re.search(r"frames (\d+),", said).group(1))
        keys = int(re.search(r"(\d+) keyframes", said).group(1))
        loading, shot, rrd = web_viewer_shot(url, tmp_path, frames, keys)
    # the viewer reports the recording it was streamed: the monitor's, every frame and every key
    from rerun.chunk import RrdReader

    assert [r.application_id for r in RrdReader(str(rrd)).recordings()] == ["kfm"]
    assert served_counts(rrd) == (frames, keys) and frames == 471
    # drawn: the performer view has content, where the page before the viewer started had none
    assert performer_ink(loading) <= INKED < performer_ink(shot), (performer_ink(loading), performer_ink(shot))
    print(f"{shot}: performer view ink {performer_ink(shot):.3f}")
