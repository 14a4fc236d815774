"""SMPL-X backend: the user's own licensed SMPL-X file through the shared numpy LBS core.

Nothing of SMPL-X ships with prox_drake; the user passes ``SMPLX_{NEUTRAL,MALE,FEMALE}.npz``
(or ``.pkl``).  Tests use fake files with the real shapes (``smplx_synthetic.py``).

File reading: ``.npz`` through ``np.load(allow_pickle=False)`` reading only numeric arrays;
``.pkl`` only through a restricted unpickler that can rebuild numpy arrays, csc/csr sparse
matrices (turned dense) and inert stand-ins for chumpy objects, and refuses every other
class (a pickle can otherwise run arbitrary code).  Every problem raises ``ModelFileError``
naming the file and the key / shape at fault.

Frame and units (SMPL-X's own): metres, +Y up, the subject faces +Z, the subject's left is
+X.  Rest frames ``T_j = [I | J_j(beta)]`` with ``J = J_regressor @ v_shaped``, so every
local axis-angle is expressed in the body axes above.  The global rotation
(= SMPL-X ``global_orient``) turns about the pelvis joint J_0 and the translation is
SMPL-X ``transl``: world = ``R (x - J_0) + J_0 + t`` for a rest-pose point x.

Parameters (``BodyParams``): ``shape`` = betas (n_betas, default 10 as PROX); ``pose``
(55, 3) local axis-angle (row 0 unused; rows 22-24 jaw, left eye, right eye; rows 25-39
left-hand and 40-54 right-hand fingers); ``extra["expression"]`` (n_expression,) (not a
fit variable); ``extra["left_hand_pca"]`` / ``["right_hand_pca"]`` (num_pca_comps,).
A finger joint's local axis-angle is ``pose[row] + hand_mean (unless flat_hand_mean) +
(pca @ hands_components[:num_pca_comps])`` for its 3 components -- the smplx package's
convention, where ``pose`` rows are zero when the hands are driven by PCA.

Pose correctives: ``v_rest += posedirs . vec(R_j - I)`` over joints 1..54 (486 values,
row-major 3x3 flattening, as SMPL-X).  They make rest positions pose-dependent, so
``evaluate`` / ``forward`` add them and the pose Jacobian gains the term
``sum_k w_nk RG_idx posedirs_n dvec(R_a)/dtheta_a`` with ``dR/dtheta = R [Jr e_i]x``.
"""

from __future__ import annotations

import json
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prox_drake.body import lbs
from prox_drake.body.model import BODY25_NAMES, CONTACT_PARTS, BodyModel, BodyOutput, BodyParams, Identity
from prox_drake.errors import ModelFileError
from prox_drake.rotations import hat, right_jacobian

N_VERTICES = 10475
N_JOINTS = 55
N_POSE_DIRS = 9 * (N_JOINTS - 1)

# Standard SMPL-X joint order.  Used as the model's joint names whatever the file says, so
# that layouts and joint limits are file-independent (npz files keep joint2num as a pickled
# object array, which we never unpickle).
SMPLX_JOINT_NAMES = (
    "Pelvis", "L_Hip", "R_Hip", "Spine1", "L_Knee", "R_Knee", "Spine2", "L_Ankle", "R_Ankle",
    "Spine3", "L_Foot", "R_Foot", "Neck", "L_Collar", "R_Collar", "Head", "L_Shoulder",
    "R_Shoulder", "L_Elbow", "R_Elbow", "L_Wrist", "R_Wrist", "Jaw", "L_Eye", "R_Eye",
) + tuple(
    f"{s}_{f}{k}" for s in "LR" for f in ("Index", "Middle", "Pinky", "Ring", "Thumb") for k in (1, 2, 3)
)  # fmt: skip
BODY_JOINT_NAMES = SMPLX_JOINT_NAMES[1:22]
LEFT_HAND_JOINTS = np.arange(25, 40)
RIGHT_HAND_JOINTS = np.arange(40, 55)
_PARENTS = np.array(
    [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15,
     20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,
     21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53],
)  # fmt: skip

# BODY_25 as PROX / SMPLify-X map SMPL-X onto OpenPose: ("j", joint) or ("v", vertex id).
BODY25_SOURCES = {
    "Nose": ("v", 9120), "Neck": ("j", 12), "RShoulder": ("j", 17), "RElbow": ("j", 19),
    "RWrist": ("j", 21), "LShoulder": ("j", 16), "LElbow": ("j", 18), "LWrist": ("j", 20),
    "MidHip": ("j", 0), "RHip": ("j", 2), "RKnee": ("j", 5), "RAnkle": ("j", 8), "LHip": ("j", 1),
    "LKnee": ("j", 4), "LAnkle": ("j", 7), "REye": ("v", 9929), "LEye": ("v", 9448),
    "REar": ("v", 616), "LEar": ("v", 6), "LBigToe": ("v", 5770), "LSmallToe": ("v", 5780),
    "LHeel": ("v", 8846), "RBigToe": ("v", 8463), "RSmallToe": ("v", 8474), "RHeel": ("v", 8635),
}  # fmt: skip
# OpenPose hand order (wrist, then thumb, index, middle, ring, pinky: 3 joints + tip each).
_FINGERTIPS = {"left": (5361, 4933, 5058, 5169, 5286), "right": (8079, 7669, 7794, 7905, 8022)}


def _hand_sources(side: str) -> list[tuple[str, int]]:
    base, wrist = (25, 20) if side == "left" else (40, 21)
    out = [("j", wrist)]
    for f, tip in zip((4, 0, 1, 3, 2), _FINGERTIPS[side]):  # SMPL-X order: index, middle, pinky, ring, thumb
        out += [("j", base + 3 * f + k) for k in range(3)] + [("v", tip)]
    return out


HAND_KEYPOINT_SOURCES = {side: _hand_sources(side) for side in ("left", "right")}


# ----------------------------------------------------------------------------- joint limits
def smplx_joint_limits() -> dict[str, np.ndarray]:
    """Joint name -> (3, 2) [lo, hi] radians per local axis (SMPL-X body axes) for the 21 body joints.

    Sign conventions (rest frames are the body axes: x = subject's left, y = up, z = forward),
    checked numerically in ``tests/test_body_smplx.py``:

    * knee: +x flexes (the ankle moves backward, -z); limited to [0, 2.6];
    * elbow: the left elbow flexes with -y, the right with +y (the wrist moves forward, +z);
    * hip: -x flexes (the knee moves forward); +z abducts the left leg, -z the right;
    * spine, neck, head: +x bends forward; ankle: -x lifts the toes.

    Right-side limits mirror the left through the x = 0 plane: (x, y, z) -> (x, -y, -z).
    Ranges are generous anatomical ones; they only keep the solver away from impossible poses.
    """
    left = {
        "Hip": [[-2.5, 0.8], [-0.9, 0.9], [-0.6, 1.2]],
        "Knee": [[0.0, 2.6], [-0.3, 0.3], [-0.2, 0.2]],
        "Ankle": [[-0.7, 1.0], [-0.6, 0.6], [-0.5, 0.5]],
        "Foot": [[-0.8, 0.8], [-0.3, 0.3], [-0.3, 0.3]],
        "Collar": [[-0.4, 0.4], [-0.5, 0.5], [-0.3, 0.7]],
        "Shoulder": [[-1.6, 1.6], [-2.3, 0.8], [-1.8, 1.6]],
        "Elbow": [[-1.0, 1.0], [-2.6, 0.0], [-0.2, 0.2]],
        "Wrist": [[-1.0, 1.0], [-0.7, 0.7], [-1.2, 1.2]],
    }
    centre = {
        "Spine1": [[-0.5, 1.0], [-0.6, 0.6], [-0.5, 0.5]],
        "Spine2": [[-0.5, 1.0], [-0.6, 0.6], [-0.5, 0.5]],
        "Spine3": [[-0.5, 1.0], [-0.6, 0.6], [-0.5, 0.5]],
        "Neck": [[-0.8, 1.0], [-1.0, 1.0], [-0.7, 0.7]],
        "Head": [[-0.6, 0.8], [-0.8, 0.8], [-0.5, 0.5]],
    }
    out = {name: np.array(lim, dtype=float) for name, lim in centre.items()}
    for part, lim in left.items():
        L = np.array(lim, dtype=float)
        R = L.copy()
        R[1:] = -L[1:, ::-1]  # mirror: negate y and z, swapping the bounds
        out[f"L_{part}"], out[f"R_{part}"] = L, R
    assert set(out) == set(BODY_JOINT_NAMES)
    return {name: out[name] for name in BODY_JOINT_NAMES}


# ----------------------------------------------------------------------------- file reading
class _ChumpyStandIn:
    """Inert replacement for chumpy objects: keeps only the array (state ``x`` or ``a[idxs]``)."""

    data: np.ndarray | None = None

    def __setstate__(self, state):
        if isinstance(state, dict) and "x" in state:
            self.data = np.asarray(_plain(state["x"]))
        elif isinstance(state, dict) and "a" in state and "idxs" in state:
            src = np.asarray(_plain(state["a"])).reshape(-1)
            data = src[np.asarray(state["idxs"], dtype=np.int64)]
            if "preferred_shape" in state:
                data = data.reshape(tuple(state["preferred_shape"]))
            self.data = data
        else:
            raise pickle.UnpicklingError("unsupported chumpy object state (expected an array or an indexed array)")


class _SparseStandIn:
    """Inert replacement for scipy csc/csr matrices; ``toarray`` rebuilds the dense array."""

    major_axis = 1  # csc: indptr runs over columns

    def __setstate__(self, state):
        if not isinstance(state, dict):
            raise pickle.UnpicklingError("unsupported sparse-matrix state")
        self.state = state

    def toarray(self) -> np.ndarray:
        s = self.state
        shape = tuple(int(n) for n in s.get("_shape", s.get("shape")))
        data = np.asarray(s["data"], dtype=float)
        indices = np.asarray(s["indices"], dtype=np.int64)
        indptr = np.asarray(s["indptr"], dtype=np.int64)
        n_major = shape[self.major_axis]
        if len(indptr) != n_major + 1 or indptr[-1] != len(data) or len(indices) != len(data):
            raise ValueError(f"inconsistent sparse matrix of shape {shape}")
        if len(indices) and (indices.min() < 0 or indices.max() >= shape[1 - self.major_axis]):
            raise ValueError(f"sparse matrix indices out of range for shape {shape}")
        major = np.repeat(np.arange(n_major), np.diff(indptr))
        out = np.zeros(shape)
        rows, cols = (indices, major) if self.major_axis == 1 else (major, indices)
        np.add.at(out, (rows, cols), data)
        return out


class _CscStandIn(_SparseStandIn):
    major_axis = 1


class _CsrStandIn(_SparseStandIn):
    major_axis = 0


_STANDINS = (_ChumpyStandIn, _CscStandIn, _CsrStandIn)


def _safe_reconstructor(cls, base, state):
    """``copyreg._reconstructor`` restricted to our stand-ins (protocol 0/1 pickles use it)."""
    if cls not in _STANDINS or base is not object or state is not None:
        raise pickle.UnpicklingError(f"refusing to reconstruct {cls!r} from {base!r}")
    return object.__new__(cls)


def _latin1_bytes(text, encoding="latin1"):
    """``_codecs.encode`` as Python 3 protocol-2 pickles use it for bytes (latin-1 only)."""
    if encoding not in ("latin1", "latin-1") or not isinstance(text, str):
        raise pickle.UnpicklingError(f"refusing _codecs.encode with encoding {encoding!r}")
    return text.encode("latin1")


def _numpy_globals() -> dict[tuple[str, str], object]:
    try:
        from numpy._core import multiarray
    except ImportError:  # numpy < 2
        from numpy.core import multiarray
    out = {("numpy", "ndarray"): np.ndarray, ("numpy", "dtype"): np.dtype}
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        out[(mod, "_reconstruct")] = multiarray._reconstruct
        out[(mod, "scalar")] = multiarray.scalar
    return out


_ALLOWED = _numpy_globals()
for _mod in ("scipy.sparse.csc", "scipy.sparse._csc"):
    _ALLOWED[(_mod, "csc_matrix")] = _CscStandIn
    _ALLOWED[(_mod, "csc_array")] = _CscStandIn
for _mod in ("scipy.sparse.csr", "scipy.sparse._csr"):
    _ALLOWED[(_mod, "csr_matrix")] = _CsrStandIn
    _ALLOWED[(_mod, "csr_array")] = _CsrStandIn
for _mod in ("copy_reg", "copyreg"):
    _ALLOWED[(_mod, "_reconstructor")] = _safe_reconstructor
_ALLOWED[("_codecs", "encode")] = _latin1_bytes
for _mod in ("__builtin__", "builtins"):
    _ALLOWED[(_mod, "object")] = object


class _Refused(pickle.UnpicklingError):
    pass


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that resolves only numpy array reconstruction, sparse matrices and chumpy stand-ins.

    Any other global (``os.system``, ``builtins.eval``, arbitrary classes...) raises, so
    loading a pickle can never run code it names.
    """

    def find_class(self, module: str, name: str):
        hit = _ALLOWED.get((module, name))
        if hit is not None:
            return hit
        if module == "chumpy" or module.startswith("chumpy."):
            return _ChumpyStandIn  # chumpy objects carry their array in the state
        raise _Refused(f"{module}.{name}")


def _plain(value):
    """Stand-ins -> numpy arrays; everything else unchanged."""
    if isinstance(value, _ChumpyStandIn):
        return value.data
    if isinstance(value, _SparseStandIn):
        return value.toarray()
    return value


_REQUIRED = ("v_template", "f", "weights", "shapedirs", "posedirs", "J_regressor", "kintree_table",
             "hands_componentsl", "hands_componentsr", "hands_meanl", "hands_meanr")  # fmt: skip


def _read_npz(path: Path) -> dict:
    out = {}
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:  # zipfile.BadZipFile, EOFError, OSError, ValueError...
        raise ModelFileError(path, f"not a readable .npz file ({type(exc).__name__}: {exc}); "
                             "is it truncated or corrupt?") from None
    if not hasattr(data, "files"):  # a bare .npy renamed to .npz
        raise ModelFileError(path, "holds a single array, not an SMPL-X archive of named arrays")
    with data:
        for key in _REQUIRED:
            if key not in data.files:
                continue
            try:
                out[key] = data[key]
            except ValueError as exc:  # an object array: would need pickle
                raise ModelFileError(path, f"array {key!r} is not numeric ({exc})") from None
            except Exception as exc:
                raise ModelFileError(path, f"array {key!r} cannot be read ({type(exc).__name__}: {exc}); "
                                     "is the file truncated or corrupt?") from None
    return out


def _read_pkl(path: Path) -> dict:
    try:
        with open(path, "rb") as fh:
            data = RestrictedUnpickler(fh, encoding="latin1").load()
    except _Refused as exc:
        raise ModelFileError(path, f"refused to load: the pickle references the disallowed class {exc}; "
                             "an SMPL-X pickle holds only numpy arrays, sparse matrices and chumpy arrays") from None
    except Exception as exc:  # EOFError, UnpicklingError, ValueError...
        raise ModelFileError(path, f"not a readable SMPL-X pickle ({type(exc).__name__}: {exc}); "
                             "is it truncated or corrupt?") from None
    if not isinstance(data, dict):
        raise ModelFileError(path, f"the pickle holds a {type(data).__name__}, expected a dict of arrays")
    out = {}
    for key, value in data.items():
        try:
            out[str(key)] = _plain(value)
        except Exception as exc:
            raise ModelFileError(path, f"entry {key!r} cannot be converted to an array ({exc})") from None
    return out


def _check(path, arrays: dict, key: str, shape: tuple, what: str = "") -> np.ndarray:
    """Fetch a numeric array and check its shape (None = any length) and finiteness."""
    if key not in arrays:
        raise ModelFileError(path, f"missing array {key!r}{what}")
    a = arrays[key]
    if not isinstance(a, np.ndarray) or a.dtype.kind not in "biuf":
        raise ModelFileError(path, f"entry {key!r} is not a numeric array (got {type(a).__name__})")
    if a.ndim != len(shape) or any(s is not None and s != g for s, g in zip(shape, a.shape)):
        exp = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ModelFileError(path, f"array {key!r} has shape {a.shape}, expected {exp}{what}")
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        bad = int(np.size(a) - np.isfinite(a).sum())
        raise ModelFileError(path, f"array {key!r} contains {bad} NaN or infinite values")
    return a


def load_smplx_arrays(path) -> dict:
    """Read and validate the numeric arrays of an SMPL-X model file.

    Returns a dict with ``v_template`` (V, 3), ``faces`` (F, 3) int64, ``weights`` (V, 55),
    ``shapedirs`` (V, 3, W) with W in {400, 20}, ``posedirs`` (V, 3, 486), ``J_regressor``
    (55, V) dense, ``parents`` (55,) (root -1), ``hands_components`` {"left","right"} ->
    (45, 45), ``hands_mean`` {"left","right"} -> (45,), and ``file_joint_names`` (55 names
    from a pickle's ``joint2num``, or None).  All float arrays are float64.

    Raises:
        ModelFileError: missing / unreadable / truncated file, missing key, wrong shape,
            NaN or infinite values, unknown shape-direction width, a pickle naming a
            disallowed class.
    """
    path = Path(path)
    if not path.exists():
        raise ModelFileError(path, "SMPL-X model file not found (pass the path to your own SMPLX_*.npz)")
    if path.is_dir():
        raise ModelFileError(path, "is a directory; expected an SMPLX_*.npz or .pkl file")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        raw = _read_npz(path)
    elif suffix == ".pkl":
        raw = _read_pkl(path)
    else:
        raise ModelFileError(path, f"unsupported suffix {path.suffix!r}; expected .npz or .pkl")
    V, J = N_VERTICES, N_JOINTS
    out: dict = {}
    out["v_template"] = _check(path, raw, "v_template", (V, 3)).astype(np.float64)
    f = _check(path, raw, "f", (None, 3))
    if f.dtype.kind == "f" and not np.array_equal(f, np.round(f)):
        raise ModelFileError(path, "array 'f' (faces) holds non-integer values")
    f = f.astype(np.int64)
    if f.size and (f.min() < 0 or f.max() >= V):
        raise ModelFileError(path, f"array 'f' has vertex ids in [{f.min()}, {f.max()}], expected [0, {V - 1}]")
    out["faces"] = f
    w = _check(path, raw, "weights", (V, J)).astype(np.float64)
    sums = w.sum(axis=1)
    if np.abs(sums - 1).max() > 1e-3:
        row = int(np.argmax(np.abs(sums - 1)))
        raise ModelFileError(path, f"rows of 'weights' must sum to 1 (row {row} sums to {sums[row]:.6g})")
    out["weights"] = w
    sd = _check(path, raw, "shapedirs", (V, 3, None))
    if sd.shape[2] not in (400, 20):
        raise ModelFileError(path, f"array 'shapedirs' has {sd.shape[2]} directions (shape {sd.shape}); expected "
                             "400 (SMPL-X v1.1: 300 shape + 100 expression) or 20 (v1.0: 10 + 10)")
    out["shapedirs"] = sd.astype(np.float64)
    pd = raw.get("posedirs")
    if isinstance(pd, np.ndarray) and pd.shape == (N_POSE_DIRS, 3 * V):  # (486, 3V) layout
        pd = _check(path, raw, "posedirs", (N_POSE_DIRS, 3 * V)).T.reshape(V, 3, N_POSE_DIRS)
    else:
        pd = _check(path, raw, "posedirs", (V, 3, N_POSE_DIRS), f" (or ({N_POSE_DIRS}, {3 * V}))")
    out["posedirs"] = np.ascontiguousarray(pd, dtype=np.float64)
    out["J_regressor"] = _check(path, raw, "J_regressor", (J, V)).astype(np.float64)
    kt = _check(path, raw, "kintree_table", (2, J)).astype(np.int64)
    parents = kt[0].copy()
    parents[0] = -1  # files store 2**32 - 1 (or -1) for the root
    if not np.array_equal(parents, _PARENTS):
        j = int(np.flatnonzero(parents != _PARENTS)[0])
        raise ModelFileError(path, f"'kintree_table' is not the SMPL-X tree: joint {j} has parent {parents[j]}, "
                             f"expected {_PARENTS[j]}")
    out["parents"] = parents
    out["hands_components"] = {s: _check(path, raw, f"hands_components{s[0]}", (45, 45)).astype(np.float64)
                               for s in ("left", "right")}
    out["hands_mean"] = {s: _check(path, raw, f"hands_mean{s[0]}", (45,)).astype(np.float64)
                         for s in ("left", "right")}
    out["file_joint_names"] = None
    j2n = raw.get("joint2num")
    if isinstance(j2n, np.ndarray) and j2n.dtype == object and j2n.shape == ():
        j2n = j2n.item()
    if isinstance(j2n, dict):
        order = sorted(j2n.items(), key=lambda kv: int(kv[1]))
        if [int(i) for _, i in order] != list(range(J)):
            raise ModelFileError(path, f"'joint2num' must map {J} names onto 0..{J - 1}")
        out["file_joint_names"] = [str(n) for n, _ in order]
    return out


# ----------------------------------------------------------------------------- the model
@dataclass
class CorrectivePointSet(lbs.PointSet):
    """A PointSet whose rest positions also carry SMPL-X pose correctives.

    Attributes (beyond ``PointSet``; rest positions are one per point, Ks = 1):
        posedirs: (N, 3, 486) pose-corrective basis per point (zero rows for joint heads),
            or None.
    """

    posedirs: np.ndarray | None = None


class SmplxModel(BodyModel):
    """SMPL-X on the shared LBS core (conventions in the module docstring).

    Args:
        model_path: the user's ``SMPLX_*.npz`` / ``.pkl``.
        n_betas: shape coefficients used (default 10, as PROX); <= 300 (v1.1) or 10 (v1.0).
        n_expression: expression coefficients (default 10); <= 100 or 10.
        num_pca_comps: hand PCA components per hand (default 12, as PROX).
        flat_hand_mean: False (PROX default) adds ``hands_mean`` to the finger poses.
        pose_correctives: apply ``posedirs`` (default True).
        body_segments_dir: PROX ``body_segments`` folder (``<part>.json`` with ``verts_ind``)
            for the contact sets, or None (no contact sets).

    Attributes beyond ``BodyModel``: ``n_betas``, ``n_expression``, ``num_pca_comps``,
    ``flat_hand_mean``, ``pose_correctives``, ``hands_components`` / ``hands_mean``
    {"left", "right"} -> (45, 45) / (45,), ``file_joint_names`` (from a pickle's joint2num,
    else None), ``shape_dir_width`` (400 or 20), ``joint_limits``.
    """

    name = "smplx"

    def __init__(
        self,
        model_path,
        n_betas: int = 10,
        n_expression: int = 10,
        num_pca_comps: int = 12,
        flat_hand_mean: bool = False,
        pose_correctives: bool = True,
        body_segments_dir=None,
    ):
        self.path = Path(model_path)
        a = load_smplx_arrays(self.path)
        width = a["shapedirs"].shape[2]
        n_shape_avail, n_expr_avail = (300, 100) if width == 400 else (10, 10)
        if not 1 <= n_betas <= n_shape_avail:
            raise ValueError(f"n_betas must be in [1, {n_shape_avail}] for this file ({width} shape directions)")
        if not 0 <= n_expression <= n_expr_avail:
            raise ValueError(f"n_expression must be in [0, {n_expr_avail}] for this file ({width} shape directions)")
        if not 0 <= num_pca_comps <= 45:
            raise ValueError("num_pca_comps must be in [0, 45]")
        self.shape_dir_width = width
        self.n_betas, self.n_expression = int(n_betas), int(n_expression)
        self.num_pca_comps = int(num_pca_comps)
        self.flat_hand_mean = bool(flat_hand_mean)
        self.pose_correctives = bool(pose_correctives)
        self.parents = a["parents"]
        self.joint_names = list(SMPLX_JOINT_NAMES)
        self.file_joint_names = a["file_joint_names"]
        self.faces = a["faces"]
        self._template = a["v_template"]
        sd = a["shapedirs"]
        dirs = np.concatenate([sd[:, :, :n_betas], sd[:, :, n_shape_avail:n_shape_avail + n_expression]], axis=2)
        # (C, V, 3) basis, C = n_betas + n_expression: shape and expression blend alike.
        self._vertex_basis = np.ascontiguousarray(np.moveaxis(dirs, 2, 0))
        self._posedirs = a["posedirs"]
        self.J_regressor = a["J_regressor"]
        self._j_template = self.J_regressor @ self._template
        self._j_basis = np.einsum("jv,cvd->cjd", self.J_regressor, self._vertex_basis)  # (C, 55, 3)
        self._skin_idx, self._skin_w = _compact_weights(a["weights"])
        self.hands_components = a["hands_components"]
        self.hands_mean = a["hands_mean"]
        self.default_shape = np.zeros(self.n_betas)
        self.shape_bounds = np.tile([-5.0, 5.0], (self.n_betas, 1))
        self.shape_names = tuple(f"beta{i}" for i in range(self.n_betas))
        self.surface_ids = np.arange(N_VERTICES)
        self.joint_limits = smplx_joint_limits()
        # The fit's ball joints: the 21 body joints after the pelvis, the ones PROX optimises
        # (VPoser's 63-dim body pose); SMPL-X has no in-line twist segments.
        self.body_joints = BODY_JOINT_NAMES
        self.twist_segments = ()
        # Body-frame directions (SMPL-X's canonical frame): left +X, forward (facing) +Z, up +Y.
        self.body_left, self.body_forward, self.body_up = np.eye(3)[0], np.eye(3)[2], np.eye(3)[1]
        self.spheres = None  # no skeleton spheres: frame.py skips self-penetration
        self._setup_tree()
        self._keypoints: CorrectivePointSet | None = None
        self._hand_keypoints: dict[str, CorrectivePointSet] = {}
        self.contact_sets = {} if body_segments_dir is None else load_body_segments(body_segments_dir)

    # ----------------------------------------------------------------- identity
    def identity(self, shape: np.ndarray, expression: np.ndarray | None = None) -> Identity:
        """Shape- and expression-dependent state (cached); coeffs = [betas, expression]."""
        shape = np.asarray(shape, dtype=float).reshape(-1)
        if len(shape) != self.n_betas:
            raise ValueError(f"shape has {len(shape)} values, this SMPL-X model uses n_betas={self.n_betas}")
        expr = np.zeros(self.n_expression) if expression is None else np.asarray(expression, float).reshape(-1)
        if len(expr) != self.n_expression:
            raise ValueError(f"expression has {len(expr)} values, expected n_expression={self.n_expression}")
        key = shape.tobytes() + b"|" + expr.tobytes()
        hit = self._identity_cache.get(key)
        if hit is None:
            if len(self._identity_cache) > 8:
                self._identity_cache.clear()
            hit = self._build_identity(shape, expr)
            self._identity_cache[key] = hit
        return hit

    def _build_identity(self, shape: np.ndarray, expr: np.ndarray | None = None) -> Identity:
        expr = np.zeros(self.n_expression) if expr is None else expr
        S, J = self.n_betas, N_JOINTS
        coeffs = np.concatenate([shape, expr])
        h = self._j_template + np.tensordot(coeffs, self._j_basis, axes=(0, 0))
        dh = np.ascontiguousarray(np.transpose(self._j_basis[:S], (1, 0, 2)))  # (J, S, 3): h is linear in beta
        rest = lbs.RestFrames(
            R=np.broadcast_to(np.eye(3), (J, 3, 3)).copy(), h=h, c=h[0].copy(),
            dR=np.zeros((J, S, 3, 3)), dh=dh, dc=dh[0].copy(),
        )
        dcoeffs = np.vstack([np.eye(S), np.zeros((self.n_expression, S))])
        return Identity(shape=shape.copy(), coeffs=coeffs, dcoeffs=dcoeffs, rest=rest)

    def root_offset(self, shape, expression: np.ndarray | None = None) -> np.ndarray:
        """(3,) the pelvis joint J_0(beta, psi): the centre of the global rotation, where the
        root joint sits at zero translation (see ``BodyModel.root_offset``).  A ``BodyParams``
        may be passed for ``shape``; its ``extra["expression"]`` is then used."""
        if isinstance(shape, BodyParams):
            expression = shape.extra.get("expression") if expression is None else expression
            shape = shape.shape
        return np.array(self.identity(shape, expression).rest.c, dtype=float)

    def rest_vertices(self, shape: np.ndarray, expression: np.ndarray | None = None) -> np.ndarray:
        """(V, 3) unposed vertices ``v_template + shapedirs beta + exprdirs psi`` (no correctives)."""
        ident = self.identity(shape, expression)
        return self._template + np.tensordot(ident.coeffs, self._vertex_basis, axes=(0, 0))

    # ----------------------------------------------------------------- pose
    def hand_pose(self, params: BodyParams, side: str) -> np.ndarray:
        """(15, 3) effective local axis-angle of one hand's finger joints (see module docstring)."""
        rows = LEFT_HAND_JOINTS if side == "left" else RIGHT_HAND_JOINTS
        return self.effective_pose(params)[rows]

    def effective_pose(self, params: BodyParams) -> np.ndarray:
        """(55, 3) local axis-angle fed to the skeleton: row 0 = global rotation, hands offset."""
        pose = params.full_pose()
        if pose.shape != (N_JOINTS, 3):
            raise ValueError(f"SMPL-X pose must be (55, 3), got {pose.shape}")
        for side, rows in (("left", LEFT_HAND_JOINTS), ("right", RIGHT_HAND_JOINTS)):
            off = np.zeros(45) if self.flat_hand_mean else self.hands_mean[side].copy()
            pca = params.extra.get(f"{side}_hand_pca")
            if pca is not None:
                pca = np.asarray(pca, dtype=float).reshape(-1)
                if len(pca) != self.num_pca_comps:
                    raise ValueError(f"{side}_hand_pca has {len(pca)} values, expected num_pca_comps="
                                     f"{self.num_pca_comps}")
                off += pca @ self.hands_components[side][: self.num_pca_comps]
            pose[rows] += off.reshape(15, 3)
        return pose

    def params_from_prox(self, result: dict) -> BodyParams:
        """BodyParams from a PROX / SMPLify-X result dict (``results/<frame>/000.pkl`` values).

        Keys (each (1, n) or (n,)): ``betas`` (or ``beta``), ``global_orient``, ``transl``,
        ``body_pose`` (63 axis-angle), ``jaw_pose``, ``leye_pose``, ``reye_pose``,
        ``expression``, ``left_hand_pose`` / ``right_hand_pose`` (num_pca_comps PCA
        coefficients, or 45 axis-angle values when the fit did not use PCA).  Missing keys
        are zero.  The frame is the result's (PROX: the flipped colour camera).
        """

        def get(*names, n):
            for name in names:
                if name in result and result[name] is not None:
                    v = np.asarray(result[name], dtype=float).reshape(-1)
                    if len(v) != n:
                        raise ValueError(f"PROX result {name!r} has {len(v)} values, expected {n}")
                    return v
            return np.zeros(n)

        p = self.rest_params(get("betas", "beta", n=self.n_betas))
        p.global_rotation = get("global_orient", n=3)
        p.translation = get("transl", n=3)
        p.pose[1:22] = get("body_pose", n=63).reshape(21, 3)
        for row, key in ((22, "jaw_pose"), (23, "leye_pose"), (24, "reye_pose")):
            p.pose[row] = get(key, n=3)
        if self.n_expression:
            p.extra["expression"] = get("expression", n=self.n_expression)
        for side, rows in (("left", LEFT_HAND_JOINTS), ("right", RIGHT_HAND_JOINTS)):
            v = result.get(f"{side}_hand_pose")
            n = 0 if v is None else np.asarray(v).size
            if n == 45:  # full axis-angle: the hand mean is still added (smplx use_pca=False)
                p.pose[rows] = np.asarray(v, dtype=float).reshape(15, 3)
            elif n:
                p.extra[f"{side}_hand_pca"] = get(f"{side}_hand_pose", n=self.num_pca_comps)
        return p

    def kinematics(self, params: BodyParams, shape_derivatives: bool = False):
        ident = self.identity(params.shape, params.extra.get("expression"))
        kin = lbs.forward_kinematics(
            ident.rest, self.effective_pose(params), np.asarray(params.translation, float), self.fronts,
            self.parents, shape_derivatives=shape_derivatives,
        )
        return ident, kin

    # ----------------------------------------------------------------- point sets
    def vertex_points(self, vertex_ids: np.ndarray | None = None) -> CorrectivePointSet:
        """CorrectivePointSet of mesh vertices (all if None); cached per id set."""
        every = vertex_ids is None
        ids = np.arange(N_VERTICES) if every else np.asarray(vertex_ids, dtype=int)
        key = b"v" + ids.tobytes()
        hit = self._point_sets.get(key)
        if hit is None:
            hit = CorrectivePointSet(
                idx=self._skin_idx[ids], w=self._skin_w[ids], P0=self._template[ids, None, :],
                basis=self._vertex_basis[:, ids, None, :], name=f"{len(ids)} vertices", ids=ids,
                posedirs=self._posedirs if every else self._posedirs[ids],  # no 120 MB copy for all
            )
            if len(self._point_sets) > 16:
                self._point_sets.clear()
            self._point_sets[key] = hit
        return hit

    def points_from_sources(self, sources, name: str = "") -> CorrectivePointSet:
        """Points that are mesh vertices ("v", id) or joint heads ("j", joint), in order.

        A vertex uses its skinning slots and pose correctives; a joint head is one slot on
        joint j with rest position ``h_j(beta) = J_reg @ v_shaped`` (basis ``J_reg @ dirs``;
        linear in beta, no correctives), so its posed position is the joint's.
        """
        N, K = len(sources), self._skin_idx.shape[1]
        C = self._vertex_basis.shape[0]
        idx = np.zeros((N, K), dtype=np.int64)
        w = np.zeros((N, K))
        P0 = np.zeros((N, 1, 3))
        basis = np.zeros((C, N, 1, 3))
        pd = np.zeros((N, 3, N_POSE_DIRS))
        for n, (kind, i) in enumerate(sources):
            if kind == "v":
                idx[n], w[n] = self._skin_idx[i], self._skin_w[i]
                P0[n, 0], basis[:, n, 0], pd[n] = self._template[i], self._vertex_basis[:, i], self._posedirs[i]
            elif kind == "j":
                idx[n, 0], w[n, 0] = i, 1.0
                P0[n, 0], basis[:, n, 0] = self._j_template[i], self._j_basis[:, i]
            else:
                raise ValueError(f"unknown point source {kind!r} (use 'v' or 'j')")
        return CorrectivePointSet(idx=idx, w=w, P0=P0, basis=basis, name=name, posedirs=pd)

    def keypoint_points(self) -> CorrectivePointSet:
        """BODY_25 keypoints (``BODY25_NAMES`` order) as PROX/SMPLify-X map SMPL-X onto them."""
        if self._keypoints is None:
            self._keypoints = self.points_from_sources([BODY25_SOURCES[n] for n in BODY25_NAMES], "BODY_25")
        return self._keypoints

    def hand_keypoint_points(self, side: str) -> CorrectivePointSet:
        """21 OpenPose hand keypoints of one side ("left"/"right"), PROX order: wrist, then
        thumb, index, middle, ring, pinky (three joints and the fingertip vertex each)."""
        if side not in self._hand_keypoints:
            self._hand_keypoints[side] = self.points_from_sources(HAND_KEYPOINT_SOURCES[side], f"{side} hand")
        return self._hand_keypoints[side]

    # ----------------------------------------------------------------- forward
    def _pose_coefficients(self, kin: lbs.Kinematics) -> np.ndarray:
        """(486,) ``vec(R_j - I)`` over joints 1..54, row-major (SMPL-X order)."""
        return (kin.Rp[1:] - np.eye(3)).reshape(-1)

    def rest_positions(self, points: lbs.PointSet, ident: Identity, kin: lbs.Kinematics) -> np.ndarray:
        """(N, Ks, 3) rest positions for this shape and pose (with pose correctives)."""
        P = points.rest_positions(ident.coeffs)
        pd = getattr(points, "posedirs", None)
        if self.pose_correctives and pd is not None:
            off = pd.reshape(-1, N_POSE_DIRS) @ self._pose_coefficients(kin)
            P = P + off.reshape(points.n, 1, 3)
        return P

    def forward(self, params: BodyParams, vertex_ids: np.ndarray | None = None) -> BodyOutput:
        """World-frame vertices (requested subset or all), joints and BODY_25 keypoints."""
        ident, kin = self.kinematics(params)
        pts = self.vertex_points(vertex_ids)
        verts, _ = lbs.skin(kin, pts, self.rest_positions(pts, ident, kin))
        kp = self.keypoint_points()
        keypoints, _ = lbs.skin(kin, kp, self.rest_positions(kp, ident, kin))
        return BodyOutput(vertices=verts, joints=kin.tF.copy(), keypoints=keypoints)

    def evaluate(self, points: lbs.PointSet, params: BodyParams, layout=None, with_jacobian: bool = False,
                 kinematics=None):
        """Positions of ``points`` (N, 3) and, optionally, their Jacobian (N, 3, layout.size).

        As ``BodyModel.evaluate`` (``kinematics`` = ``self.kinematics(params, ...)`` reused
        across point sets), with pose correctives in the rest positions and in the pose
        Jacobian.
        """
        need_shape = with_jacobian and layout is not None and layout.n_shape_free > 0
        ident, kin = kinematics if kinematics is not None else self.kinematics(params, shape_derivatives=need_shape)
        P = self.rest_positions(points, ident, kin)
        x, contrib = lbs.skin(kin, points, P)
        if not with_jacobian:
            return x
        dP = points.rest_position_derivative(ident.dcoeffs) if need_shape and points.basis is not None else None
        return x, self._jacobian(kin, points, P, dP, contrib, params, layout)

    # ----------------------------------------------------------------- Jacobians
    def _pose_jacobian(self, kin, points, contrib, params, active) -> np.ndarray:
        # The shared assembly in BodyModel._jacobian; the pose block adds the correctives.
        return self.pose_jacobian(kin, points, contrib, self.effective_pose(params), active)

    def pose_jacobian(self, kin, points, contrib, pose: np.ndarray, active: np.ndarray) -> np.ndarray:
        """d x_n / d theta_a (N, 3, A, 3): the LBS term plus the pose-corrective term.

        Corrective term for a non-root active joint a: ``A_n P_na D_a`` with
        ``A_n = sum_k w_nk RG_idx`` (3, 3), ``P_na = posedirs_n[:, 9(a-1):9a]`` (3, 9) and
        ``D_a = dvec(R_a)/dtheta_a`` (9, 3), column i = ``vec(R_a [Jr(theta_a) e_i]x)``.
        """
        Jp = lbs.pose_jacobian(kin, points, contrib, pose, active, self.subtree)
        pd = getattr(points, "posedirs", None)
        sel = np.flatnonzero(active > 0)
        if not self.pose_correctives or pd is None or len(sel) == 0:
            return Jp
        a = active[sel]
        Jr = right_jacobian(pose[a])  # (A, 3, 3)
        dR = kin.Rp[a][:, None] @ hat(np.swapaxes(Jr, -1, -2))  # (A, i, 3, 3): R [Jr e_i]x
        D = np.swapaxes(dR.reshape(len(a), 3, 9), -1, -2)  # (A, 9, i)
        N = points.n
        key = ("posedirs", a.tobytes())
        pdA = points._cache.get(key)
        if pdA is None:  # the active joints' 9 columns per point, gathered once per point set
            pdA = np.ascontiguousarray(pd.reshape(N, 3, N_JOINTS - 1, 9)[:, :, a - 1, :])  # (N, 3, A, 9)
            points._cache = {k: v for k, v in points._cache.items() if k[0] != "posedirs"}
            points._cache[key] = pdA
        dd = np.einsum("ndak,aki->ndai", pdA, D, optimize=True)  # (N, 3d, A, 3i) rest offset rates
        Aw = np.einsum("nk,nkab->nab", points.w, kin.RG[points.idx])  # blended skinning rotation
        corr = np.matmul(Aw, dd.reshape(N, 3, -1)).reshape(N, 3, len(a), 3)
        if np.array_equal(sel, np.arange(sel[0], sel[0] + len(sel))):
            Jp[:, :, sel[0]:sel[0] + len(sel), :] += corr  # usual case: a slice, no fancy-index copy
        else:
            Jp[:, :, sel, :] += corr
        return Jp

    def hand_pca_jacobian(self, points: lbs.PointSet, params: BodyParams, side: str) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, 3) and d x / d ``{side}_hand_pca`` (N, 3, num_pca_comps).

        The finger axis-angles are ``... + pca @ components[:n]``, so the Jacobian is the
        pose Jacobian of the 15 finger joints (45 columns) times ``components[:n].T``.
        """
        rows = LEFT_HAND_JOINTS if side == "left" else RIGHT_HAND_JOINTS
        ident, kin = self.kinematics(params)
        P = self.rest_positions(points, ident, kin)
        x, contrib = lbs.skin(kin, points, P)
        Jp = self.pose_jacobian(kin, points, contrib, self.effective_pose(params), rows)
        return x, Jp.reshape(points.n, 3, 45) @ self.hands_components[side][: self.num_pca_comps].T


def _compact_weights(weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dense (V, J) skinning weights -> (V, K) joint indices and weights (exact: every nonzero).

    Padding slots point at joint 0 with weight 0 (harmless in every sum).
    """
    nz = weights != 0
    K = int(nz.sum(axis=1).max())
    order = np.argsort(~nz, axis=1, kind="stable")[:, :K]  # nonzero columns first
    w = np.take_along_axis(weights, order, axis=1)
    idx = np.where(w != 0, order, 0)
    return idx.astype(np.int64), w


def load_body_segments(folder) -> dict[str, np.ndarray]:
    """PROX contact parts from ``<folder>/<part>.json`` (``verts_ind``): name -> sorted unique ids."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ModelFileError(folder, "body_segments folder not found")
    out = {}
    for part in CONTACT_PARTS:
        p = folder / f"{part}.json"
        if not p.exists():
            raise ModelFileError(p, f"missing contact part {part!r} (PROX body_segments/{part}.json)")
        try:
            with open(p) as fh:
                ids = np.asarray(json.load(fh)["verts_ind"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ModelFileError(p, f"cannot read 'verts_ind' ({type(exc).__name__}: {exc})") from None
        if ids.ndim != 1 or ids.dtype.kind not in "iu" or (ids.size and (ids.min() < 0 or ids.max() >= N_VERTICES)):
            raise ModelFileError(p, f"'verts_ind' must be vertex ids in [0, {N_VERTICES - 1}]")
        out[part] = np.unique(ids.astype(np.int64))
    return out


__all__ = [
    "BODY25_SOURCES", "BODY_JOINT_NAMES", "HAND_KEYPOINT_SOURCES", "SMPLX_JOINT_NAMES", "CorrectivePointSet",
    "RestrictedUnpickler", "SmplxModel", "load_body_segments", "load_smplx_arrays", "smplx_joint_limits",
]  # fmt: skip
