"""Fake SMPL-X model files with the real keys and array shapes, for tests and benchmarks.

The arrays are random but plausible: a rough humanoid template in SMPL-X axes (metres,
+Y up, facing +Z, the subject's left at +X), vertices scattered along the bones of the
real 55-joint SMPL-X tree, normalised skinning weights (<= 4 joints per vertex), a joint
regressor whose rows average the 20 template vertices nearest each designed joint (rows
sum to 1), smooth shape directions, small random pose correctives and orthonormal hand
PCA components.  The BODY_25 and fingertip vertex ids are placed where those landmarks are
on a real body, so keypoint tests exercise sensible geometry.  Nothing here is derived
from the licensed model: never ship these files as a body model.
"""

from __future__ import annotations

import contextlib
import pickle
import sys
import types
from pathlib import Path

import numpy as np

N_VERTICES = 10475
N_FACES = 20908
N_JOINTS = 55
N_POSE_DIRS = 486  # 9 * 54 non-root joints

# The real SMPL-X kinematic tree (kintree_table[0]); the root is -1 here (files store 2**32 - 1).
SMPLX_PARENTS = np.array(
    [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15,
     20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,
     21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53],
    dtype=np.int64,
)  # fmt: skip

# Designed rest joint positions of the first 25 joints (metres, SMPL-X axes).
_BODY_JOINTS = np.array([
    [0.0, 0.0, 0.0], [0.09, -0.08, 0.0], [-0.09, -0.08, 0.0], [0.0, 0.10, -0.02],
    [0.10, -0.47, 0.01], [-0.10, -0.47, 0.01], [0.0, 0.24, -0.01], [0.11, -0.87, -0.03],
    [-0.11, -0.87, -0.03], [0.0, 0.30, 0.01], [0.12, -0.93, 0.10], [-0.12, -0.93, 0.10],
    [0.0, 0.52, -0.01], [0.07, 0.43, 0.0], [-0.07, 0.43, 0.0], [0.0, 0.60, 0.03],
    [0.18, 0.46, -0.01], [-0.18, 0.46, -0.01], [0.44, 0.45, -0.03], [-0.44, 0.45, -0.03],
    [0.70, 0.45, -0.02], [-0.70, 0.45, -0.02], [0.0, 0.57, 0.05], [0.03, 0.66, 0.09],
    [-0.03, 0.66, 0.09],
])  # fmt: skip
# Left-hand finger bases in SMPL-X order (index, middle, pinky, ring, thumb) and phalanx steps.
_FINGER_BASES = np.array([[0.79, 0.45, 0.03], [0.80, 0.45, 0.01], [0.77, 0.45, -0.04], [0.79, 0.45, -0.02],
                          [0.73, 0.43, 0.04]])
_FINGER_STEPS = np.array([[0.03, 0.0, 0.0]] * 4 + [[0.025, -0.005, 0.015]])


def designed_joints() -> np.ndarray:
    """(55, 3) designed rest joint positions of the fake humanoid (metres, SMPL-X axes)."""
    J = np.zeros((N_JOINTS, 3))
    J[:25] = _BODY_JOINTS
    for f in range(5):
        for p in range(3):
            J[25 + 3 * f + p] = _FINGER_BASES[f] + p * _FINGER_STEPS[f]
    J[40:55] = J[25:40] * np.array([-1.0, 1.0, 1.0])  # the right hand mirrors the left
    return J


# Landmark vertex ids (PROX/SMPLify-X BODY_25 extras and fingertips): (joint, position).
def _landmarks(J: np.ndarray) -> dict[int, tuple[int, np.ndarray]]:
    m = np.array([-1.0, 1.0, 1.0])
    lm = {
        9120: (15, np.array([0.0, 0.63, 0.12])),  # nose
        9929: (24, J[24] + [0.0, 0.0, 0.012]),  # right eye
        9448: (23, J[23] + [0.0, 0.0, 0.012]),  # left eye
        616: (15, np.array([-0.08, 0.63, 0.0])),  # right ear
        6: (15, np.array([0.08, 0.63, 0.0])),  # left ear
        5770: (10, np.array([0.10, -0.97, 0.18])),  # left big toe
        5780: (10, np.array([0.16, -0.97, 0.15])),  # left small toe
        8846: (7, np.array([0.11, -0.97, -0.07])),  # left heel
    }
    for left, right in ((5770, 8463), (5780, 8474), (8846, 8635)):
        j, p = lm[left]
        lm[right] = (j + 1, p * m)
    # fingertips: thumb, index, middle, ring, pinky (last phalanx joint + one step)
    for side, ids, base in (("L", (5361, 4933, 5058, 5169, 5286), 25), ("R", (8079, 7669, 7794, 7905, 8022), 40)):
        for vid, f in zip(ids, (4, 0, 1, 3, 2)):
            j = base + 3 * f + 2
            step = _FINGER_STEPS[f] * (1.0 if side == "L" else m)
            lm[vid] = (j, J[j] + 0.8 * step)
    return lm


def fake_smplx_arrays(n_shape_dirs: int = 400, seed: int = 0) -> dict[str, np.ndarray]:
    """The arrays of a fake SMPL-X file (real keys and shapes), as a dict.

    Returns: ``v_template`` (10475, 3), ``f`` (20908, 3), ``weights`` (10475, 55),
    ``shapedirs`` (10475, 3, n_shape_dirs), ``posedirs`` (10475, 3, 486), ``J_regressor``
    (55, 10475) dense, ``kintree_table`` (2, 55) (root parent 2**32 - 1 as in real files),
    ``hands_componentsl/r`` (45, 45) orthonormal rows, ``hands_meanl/r`` (45,).
    """
    rng = np.random.default_rng(seed)
    V, J = N_VERTICES, N_JOINTS
    Jd = designed_joints()
    children = {j: [c for c in range(J) if SMPLX_PARENTS[c] == j] for j in range(J)}
    # Vertex budget per joint: fingers and eyes small, the rest shared by the body joints.
    counts = np.full(J, 0)
    counts[25:] = 30
    counts[[23, 24]] = 40
    counts[22] = 100
    body = np.arange(22)
    counts[body] = (V - counts.sum()) // len(body)
    counts[0] += V - counts.sum()
    home = np.repeat(np.arange(J), counts)
    radius = np.full(J, 0.05)
    radius[[0, 3, 6, 9]] = 0.12
    radius[[12, 15]] = 0.07
    radius[22:25] = 0.02
    radius[25:] = 0.008
    u = rng.uniform(0.0, 1.0, V)
    v = np.empty((V, 3))
    w = np.zeros((V, J))
    for j in range(J):
        sel = home == j
        kids = children[j]
        end = Jd[kids].mean(axis=0) if kids else Jd[j] + (Jd[j] - Jd[SMPLX_PARENTS[j]]) * 0.3
        v[sel] = Jd[j] + u[sel, None] * (end - Jd[j]) + radius[j] * rng.normal(size=(sel.sum(), 3)) / np.sqrt(3)
        w[sel, j] = 1.0
        if j > 0:
            w[sel, SMPLX_PARENTS[j]] += rng.uniform(0.0, 0.3, sel.sum()) * (1 - u[sel])
            if SMPLX_PARENTS[j] > 0:
                gp = SMPLX_PARENTS[SMPLX_PARENTS[j]]
                w[sel, gp] += rng.uniform(0.0, 0.05, sel.sum()) * (rng.uniform(size=sel.sum()) < 0.3)
        if kids:
            w[sel, kids[0]] += 0.4 * u[sel]
    for vid, (j, p) in _landmarks(Jd).items():
        v[vid] = p
        w[vid] = 0.0
        w[vid, j] = 0.9
        w[vid, SMPLX_PARENTS[j]] = 0.1
    w /= w.sum(axis=1, keepdims=True)
    # Joint regressor: the 20 vertices nearest each designed joint, random positive weights.
    Jreg = np.zeros((J, V))
    d2 = ((Jd[:, None, :] - v[None]) ** 2).sum(-1)
    near = np.argpartition(d2, 20, axis=1)[:, :20]
    rows = rng.uniform(0.5, 1.5, (J, 20))
    Jreg[np.arange(J)[:, None], near] = rows / rows.sum(axis=1, keepdims=True)
    # Shape directions: smooth linear fields of the template plus a little noise, decaying
    # with the index so the first betas matter most (as PCA shape spaces do).
    centred = v - v.mean(axis=0)
    A = rng.normal(size=(n_shape_dirs, 3, 3)) * (0.03 / (1.0 + np.arange(n_shape_dirs) / 10.0))[:, None, None]
    decay = (0.002 / (1.0 + np.arange(n_shape_dirs) / 10.0)).astype(np.float32)
    shapedirs = np.einsum("vb,kab->vak", centred, A).astype(np.float32)
    shapedirs += rng.standard_normal(size=shapedirs.shape, dtype=np.float32) * decay
    posedirs = rng.standard_normal(size=(V, 3, N_POSE_DIRS), dtype=np.float32) * np.float32(2e-3)
    base = rng.integers(0, V - 2, N_FACES)
    faces = base[:, None] + np.arange(3)[None]
    kintree = np.stack([SMPLX_PARENTS, np.arange(J)])
    kintree[0, 0] = 2**32 - 1
    out = {
        "v_template": v,
        "f": faces.astype(np.uint32),
        "weights": w,
        "shapedirs": shapedirs,
        "posedirs": posedirs,
        "J_regressor": Jreg,
        "kintree_table": kintree.astype(np.int64),
    }
    for side in "lr":
        out[f"hands_components{side}"] = np.linalg.qr(rng.normal(size=(45, 45)))[0].T.copy()
        out[f"hands_mean{side}"] = rng.normal(size=45) * 0.15
    return out


def write_fake_smplx(
    path,
    n_shape_dirs: int = 400,
    seed: int = 0,
    with_joint2num: bool = False,
    fmt: str = "npz",
    chumpy_shapedirs: bool = False,
) -> Path:
    """Write a fake SMPL-X model file and return its path.

    Args:
        path: output file (the suffix is not changed; use ``.npz`` / ``.pkl``).
        n_shape_dirs: 400 (v1.1: 300 shape + 100 expression) or 20 (v1.0: 10 + 10).
        seed: random seed (same seed, same arrays in either format).
        with_joint2num: also store ``joint2num`` (name -> index dict; an object array in an
            npz, which body-models needs to read joint names).
        fmt: ``"npz"`` (uncompressed) or ``"pkl"`` (pickle protocol 2 like the original
            files, ``J_regressor`` as a ``scipy.sparse.csc_matrix``).
        chumpy_shapedirs: pkl only: store ``shapedirs`` as a stand-in ``chumpy.ch.Ch``
            object (state ``{"x": array}``), as some original SMPL-family pickles do.
    """
    from prox_drake.body.smplx import SMPLX_JOINT_NAMES

    path = Path(path)
    arrays = fake_smplx_arrays(n_shape_dirs, seed)
    if with_joint2num:
        arrays["joint2num"] = {name: i for i, name in enumerate(SMPLX_JOINT_NAMES)}
    if fmt == "npz":
        if with_joint2num:
            arrays["joint2num"] = np.array(arrays["joint2num"], dtype=object)
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)
    elif fmt == "pkl":
        from scipy import sparse

        arrays["J_regressor"] = sparse.csc_matrix(arrays["J_regressor"])
        with _fake_chumpy_module() as Ch:
            if chumpy_shapedirs:
                arrays["shapedirs"] = Ch(arrays["shapedirs"])
            with open(path, "wb") as fh:
                pickle.dump(arrays, fh, protocol=2)
    else:
        raise ValueError(f"fmt must be 'npz' or 'pkl', got {fmt!r}")
    return path


@contextlib.contextmanager
def _fake_chumpy_module():
    """Temporarily register a module ``chumpy.ch`` with a minimal ``Ch`` so pickle can name it."""
    pkg = types.ModuleType("chumpy")
    mod = types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = np.asarray(x)

        def __getstate__(self):
            return {"x": self.x}

    Ch.__module__ = "chumpy.ch"
    Ch.__qualname__ = "Ch"
    mod.Ch = Ch
    pkg.ch = mod
    saved = {k: sys.modules.get(k) for k in ("chumpy", "chumpy.ch")}
    sys.modules["chumpy"], sys.modules["chumpy.ch"] = pkg, mod
    try:
        yield Ch
    finally:
        for k, m in saved.items():
            if m is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = m


__all__ = ["SMPLX_PARENTS", "designed_joints", "fake_smplx_arrays", "write_fake_smplx"]
