"""MapStore.snapshot: reads inside it see one state of the file while another connection commits lines
(a restarted trigger rebuilding its grid while the mapper writes; found by the kill -9 fault test)."""

from __future__ import annotations

import numpy as np

from services.seafloor_mapper.store import MapStore


def _line(store: MapStore, seq: int, n: int) -> None:
    pts = np.column_stack([np.full(n, float(seq)), np.arange(n, dtype=float), np.full(n, 10.0)])
    store.add_scanline(seq, 10**18 + seq, pts, np.full(n, 0.1), sigmas_m=np.full(n, 0.01))
    store.commit()


def test_reads_in_a_snapshot_see_one_state_while_a_writer_commits(tmp_path):
    path = tmp_path / "map.sqlite"
    with MapStore(path, dive="d1") as writer, MapStore(path, dive="d1") as reader:
        _line(writer, 0, 5)
        with reader.snapshot():
            points, _, _, _ = reader.points("this")
            _line(writer, 1, 7)  # committed by the mapper between the reader's two queries
            sigmas = reader.height_sigmas("this")
            _, stamps, _ = reader.scanlines("this")
        assert len(points) == len(sigmas) == 5 and len(stamps) == 1
        # outside it, the next read sees the new line
        assert len(reader.height_sigmas("this")) == 12 and len(reader.scanlines("this")[1]) == 2
