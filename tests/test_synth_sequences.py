"""Synthetic sequences: smooth motion, planted feet, constraints kept on every frame."""

from __future__ import annotations

import json

import numpy as np
import pytest

from prox_drake.body import load_body_model
from prox_drake.io import ProxDataset
from prox_drake.scene import SDFGrid
from prox_drake.synth.generate import SynthConfig, generate

N = 60


@pytest.fixture(scope="module")
def seqs(tmp_path_factory):
    out = tmp_path_factory.mktemp("seq")
    cfg = SynthConfig.quick(out, seed=1, scenes=("open_area", "office"), frames=0, sequences=("walk", "stand_up"),
                            sequence_frames=N, image_scale=0.05, depth=False, progress=False)
    generate(cfg)
    ds = ProxDataset(out)
    model = load_body_model("anny")
    result = {}
    for rec in ds.recordings():
        meta = json.loads((out / "ground_truth" / rec / "meta.json").read_text())
        gts = [np.load(out / "ground_truth" / rec / f"{f}.npz") for f in ds.frames(rec)]
        result[meta["action"]] = {"rec": rec, "meta": meta, "ds": ds, "model": model,
                                  "V": np.stack([g["vertices"].astype(float) for g in gts]),
                                  "J": np.stack([g["joints"] for g in gts]),
                                  "K": np.stack([g["keypoints"] for g in gts]),
                                  "contact": np.stack([g["contact"] for g in gts])}
    return result


def _acc(X: np.ndarray) -> np.ndarray:
    """(T-2, N) acceleration magnitudes, m/s^2, at 30 fps."""
    return np.linalg.norm(X[2:] - 2 * X[1:-1] + X[:-2], axis=-1) * 30.0**2


@pytest.mark.parametrize("action", ["walk", "stand_up"])
def test_smooth(seqs, action):
    s = seqs[action]
    assert len(s["V"]) == N and s["meta"]["fps"] == 30
    acc = _acc(s["J"])
    # A 2 cm jump between frames alone would give 18 m/s^2 at the root; real gait toes peak ~50.
    assert _acc(s["J"][:, :1]).max() < 20.0
    assert np.median(acc) < 5.0 and np.percentile(acc, 99) < 80.0
    kp = _acc(s["K"])
    assert kp.max() < 100.0


def test_walk_moves_and_feet_do_not_skate(seqs):
    s = seqs["walk"]
    m = s["model"]
    root = s["J"][:, 0]
    speed = np.linalg.norm(root[-1, :2] - root[0, :2]) / ((N - 1) / 30)
    assert 0.5 < speed < 1.6
    frames = s["meta"]["frames"]
    stances = [f["stance"] for f in frames]
    assert {"L", "R"} <= set(stances)
    V = s["V"]
    for t in range(N - 1):
        if stances[t] == stances[t + 1]:
            ids = m.contact_sets[f"{stances[t]}_Leg"]
            v = np.linalg.norm(V[t + 1, ids, :2] - V[t, ids, :2], axis=1) * 30
            assert v.max() < 0.05, (t, v.max())
    # Sole vertices labelled in contact at both ends of a frame pair: mean speed (the eval metric).
    feet = np.concatenate([m.contact_sets["L_Leg"], m.contact_sets["R_Leg"]])
    c = s["contact"][:, feet]
    both = c[:-1] & c[1:]
    sp = np.linalg.norm(V[1:, feet, :2] - V[:-1, feet, :2], axis=-1) * 30
    assert both.any() and sp[both].mean() < 0.05


@pytest.mark.parametrize("action", ["walk", "stand_up"])
def test_every_frame_keeps_constraints(seqs, action):
    s = seqs[action]
    m = s["model"]
    scene = s["rec"].split("_")[0]
    grid = SDFGrid.load_prox(s["ds"].sdf_dir, scene)
    surf = np.asarray(m.surface_ids)
    for t, info in enumerate(s["meta"]["frames"]):
        assert grid.query(s["V"][t, surf]).min() >= -0.005, (t, info)
        assert info["contact_parts"], t
        if action == "walk":
            assert f"{info['stance']}_Leg" in info["contact_parts"]
        else:
            assert {"L_Leg", "R_Leg"} <= set(info["contact_parts"])
    if action == "stand_up":
        first, last = s["meta"]["frames"][0], s["meta"]["frames"][-1]
        assert "gluteus" in first["contact_parts"] and "gluteus" not in last["contact_parts"]
        assert s["J"][-1, 0, 2] > s["J"][0, 0, 2] + 0.2  # the pelvis rises
