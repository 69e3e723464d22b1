"""Process supervision helpers: what counts as a Fast DDS shared-memory orphan (the node tests' leak check)."""

from __future__ import annotations

import os

import pytest

from lfo_learner.tools.processes import SHM_DIR, shm_orphans, shm_segments

pytestmark = pytest.mark.skipif(not SHM_DIR.is_dir(), reason="no /dev/shm")


def test_an_unused_segment_is_an_orphan_and_an_open_one_is_not():
    before = shm_segments()
    seg = SHM_DIR / f"fastrtps_lfotest{os.getpid():x}"
    mutex = SHM_DIR / f"sem.fastrtps_port{40000 + os.getpid() % 20000}_mutex"
    seg.write_bytes(b"x")
    mutex.write_bytes(b"x")
    try:
        left = shm_orphans(before)
        assert seg.name in left  # a participant's segment nobody uses: a leak
        assert mutex.name not in left  # per-port mutexes stay by Fast DDS design
        with open(seg, "rb"):
            assert seg.name not in shm_orphans(before)  # held by a live process: not an orphan
    finally:
        seg.unlink(missing_ok=True)
        mutex.unlink(missing_ok=True)
    assert seg.name not in shm_orphans(before)
