"""Same seed => identical ground truth, keypoints and JSON; different seed => different data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from prox_drake.synth.generate import SynthConfig, generate


def _tiny(out: Path, seed: int):
    cfg = SynthConfig.quick(out, seed=seed, frames=2, image_scale=0.05, depth=False, progress=False)
    generate(cfg)
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return [_tiny(tmp_path_factory.mktemp(name), seed) for name, seed in (("a", 7), ("b", 7), ("c", 8))]


def _files(root: Path, pattern: str) -> list[Path]:
    return sorted(p.relative_to(root) for p in root.rglob(pattern))


def test_same_seed_identical(runs):
    a, b, _ = runs
    npz = _files(a, "*.npz")
    assert npz and npz == _files(b, "*.npz")
    for rel in npz:
        with np.load(a / rel) as za, np.load(b / rel) as zb:
            assert za.files == zb.files
            for key in za.files:
                assert np.array_equal(za[key], zb[key]), (rel, key)
    js = _files(a, "*.json")
    assert any("keypoints" in str(p) for p in js) and js == _files(b, "*.json")
    for rel in js:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    for rel in _files(a, "*.npy") + _files(a, "*.ply"):
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


def test_different_seed_differs(runs):
    a, _, c = runs
    va = [np.load(p)["vertices"] for p in sorted(a.rglob("*.npz"))]
    vc = [np.load(p)["vertices"] for p in sorted(c.rglob("*.npz"))]
    assert not any(np.array_equal(x, y) for x, y in zip(va, vc))
    assert (a / "scenes" / "SynLivingRoom.ply").read_bytes() != (c / "scenes" / "SynLivingRoom.ply").read_bytes()
