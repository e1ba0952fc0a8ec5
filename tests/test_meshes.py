"""asp.meshes' disk cache of convex parts: written once, whole, and read back as decomposed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from asp import meshes


@pytest.mark.skipif(not meshes.coacd_available(), reason="coacd is not installed")
def test_convex_parts_are_cached_once_and_read_back_alike(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import coacd

    monkeypatch.setenv("ASP_CACHE", str(tmp_path))
    runs = []
    run = coacd.run_coacd
    monkeypatch.setattr(coacd, "run_coacd", lambda *a, **k: runs.append(1) or run(*a, **k))
    shape = trimesh.creation.annulus(r_min=0.3, r_max=0.5, height=0.2)
    first = meshes._decompose(shape)
    again = meshes._decompose(shape)
    assert len(runs) == 1, "the second call reads the cache"
    assert len(first) == len(again) > 1 and all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    names = [p.name for p in meshes.cache_dir().iterdir()]
    assert len(names) == 1 and names[0].endswith(".npz"), f"one file, no temporary left: {names}"
