"""SMPL-X parameters as PROX writes them (``results/<frame>/000.pkl``), and back.

PROX (``prox/fit_single_frame.py``) pickles one dict per person: the body model's
parameters plus the (fixed) camera's, each a float32 array with a leading batch dimension
of 1, in the **colour-camera frame C** (PROX's camera is the identity: ``camera_rotation``
= I, ``camera_translation`` = 0; its viewers move the mesh to the scene with
``cam2world`` = our ``X_WC``).  We write the same, so ``smplx.create(...)(**pkl)`` (extra
keys go to its ``**kwargs``) followed by ``X_WC`` rebuilds our world-frame vertices.

=====================  =========  ===========================================================
key                    shape      meaning
=====================  =========  ===========================================================
``betas``              (1, nb)    shape coefficients (nb = the model's ``n_betas``, PROX 10)
``global_orient``      (1, 3)     axis-angle (rad) of the pelvis in C, about the pelvis joint J_0
``transl``             (1, 3)     metres, C: ``v_C = R (x - J_0) + J_0 + transl``
``body_pose``          (1, 63)    the 21 body joints (SMPL-X joints 1-21), parent-relative
                                  axis-angle (PROX: the VPoser decoder's output)
``left_hand_pose``     (1, nc)    hand PCA coefficients (nc = ``num_pca_comps``, PROX 12), or
``right_hand_pose``    (1, 45)    the 15 finger joints' axis-angle when the fit moved fingers
                                  individually (load those with ``use_pca=False``)
``jaw_pose``           (1, 3)     SMPL-X joint 22; ``leye_pose`` / ``reye_pose``: joints 23 / 24
``expression``         (1, ne)    expression coefficients (omitted when ``n_expression`` = 0)
``camera_rotation``    (1, 3, 3)  identity (PROX's fixed camera)
``camera_translation`` (1, 3)     zeros
=====================  =========  ===========================================================

Hand convention: the values are for ``smplx.create(model_type="smplx", use_pca=True,
num_pca_comps=model.num_pca_comps, flat_hand_mean=model.flat_hand_mean)`` -- PROX's
``use_pca: True, num_pca_comps: 12, flat_hand_mean: False`` with our defaults -- i.e. a
finger joint's axis-angle is ``hands_mean (unless flat) + pca @ hands_components[:nc]``,
exactly ``SmplxModel.effective_pose``.  PROX's ``pose_embedding`` (VPoser latent) is not
written: we fit the body pose directly and have no VPoser.
"""

from __future__ import annotations

import os

import numpy as np

from prox_drake.body.model import BodyParams
from prox_drake.errors import InputError
from prox_drake.rotations import log, rodrigues

_HAND_ROWS = {"left": np.arange(25, 40), "right": np.arange(40, 55)}


def _frame_change(model, params: BodyParams, X_AB: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(global_rotation, translation) of ``params`` (given in frame B) expressed in frame A.

    SMPL-X: ``v_B = R (x - J_0) + J_0 + t``, so ``v_A = R_AB v_B + p_AB`` gives
    ``R' = R_AB R`` and ``t' = R_AB (J_0 + t) + p_AB - J_0`` (J_0 = ``model.root_offset``).
    """
    X_AB = np.asarray(X_AB, dtype=float).reshape(4, 4)
    R_AB, p_AB = X_AB[:3, :3], X_AB[:3, 3]
    J0 = model.root_offset(params)
    rot = log(R_AB @ rodrigues(np.asarray(params.global_rotation, float)))
    t = R_AB @ (J0 + np.asarray(params.translation, float)) + p_AB - J0
    return rot, t


def _inverse(X: np.ndarray) -> np.ndarray:
    X = np.asarray(X, dtype=float).reshape(4, 4)
    out = np.eye(4)
    out[:3, :3] = X[:3, :3].T
    out[:3, 3] = -X[:3, :3].T @ X[:3, 3]
    return out


def smplx_prox_params(model, params: BodyParams, X_WC: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """PROX's pkl dict (module docstring) for a fitted SMPL-X body.

    Args:
        model: the ``SmplxModel`` the parameters belong to (its J_0, hand PCA, n_expression).
        params: fitted parameters in the world frame W (as the fit and our npz hold them).
        X_WC: (4, 4) camera pose (PROX's ``cam2world``); the pkl is then in the colour camera
            frame C as PROX's.  None: the pkl stays in W (camera still the identity).

    Returns:
        key -> float32 array of shape (1, n) / (1, 3, 3).
    """
    if X_WC is None:
        rot, t = np.asarray(params.global_rotation, float), np.asarray(params.translation, float)
    else:
        rot, t = _frame_change(model, params, _inverse(X_WC))
    pose = np.asarray(params.pose, dtype=float)
    if pose.shape != (55, 3):
        raise ValueError(f"SMPL-X pose must be (55, 3), got {pose.shape}")
    out = {
        "betas": np.asarray(params.shape, float).reshape(1, -1),
        "global_orient": rot.reshape(1, 3),
        "transl": t.reshape(1, 3),
        "body_pose": pose[1:22].reshape(1, 63),
        "jaw_pose": pose[22].reshape(1, 3),
        "leye_pose": pose[23].reshape(1, 3),
        "reye_pose": pose[24].reshape(1, 3),
    }
    for side, rows in _HAND_ROWS.items():
        pca = params.extra.get(f"{side}_hand_pca")
        if model.num_pca_comps and not np.any(pose[rows]):
            # PROX's form: the PCA coefficients (zeros = the mean hand, as the fit leaves them).
            value = np.zeros(model.num_pca_comps) if pca is None else np.asarray(pca, float).reshape(-1)
        else:
            # Individually posed fingers are not in the PCA span: the 45 axis-angle values
            # smplx takes with use_pca=False (it still adds the mean unless flat_hand_mean).
            value = pose[rows].reshape(-1).copy()
            if pca is not None and model.num_pca_comps:
                value += np.asarray(pca, float).reshape(-1) @ model.hands_components[side][: model.num_pca_comps]
        out[f"{side}_hand_pose"] = value.reshape(1, -1)
    expression = params.extra.get("expression")
    if model.n_expression:
        expression = np.zeros(model.n_expression) if expression is None else expression
        out["expression"] = np.asarray(expression, float).reshape(1, -1)
    out["camera_rotation"] = np.eye(3)[None]
    out["camera_translation"] = np.zeros((1, 3))
    return {k: v.astype(np.float32) for k, v in out.items()}


PARAM_KEYS = ("betas", "beta", "global_orient", "transl", "body_pose", "left_hand_pose", "right_hand_pose",
              "jaw_pose", "leye_pose", "reye_pose", "expression")


def pkl_body_params(model, prox: dict, path: str | os.PathLike | None = None) -> BodyParams:
    """``model.params_from_prox`` of a PROX-style pkl dict, in the pkl's own frame, with its values
    checked: InputError naming ``path`` on non-numeric or non-finite values (HuMoR notes some
    PROX fits hold NaN) or sizes the model does not take.  Keys: ``PARAM_KEYS`` (missing: zero).
    """
    values = {}
    for key in PARAM_KEYS:
        if key in prox and prox[key] is not None:
            try:
                v = np.asarray(prox[key], dtype=float)
            except (TypeError, ValueError):
                raise InputError(path, f"{key!r} is not numeric") from None
            if not np.all(np.isfinite(v)):
                raise InputError(path, f"{key!r} holds NaN or infinite values")
            values[key] = v
    try:
        return model.params_from_prox(values)
    except ValueError as exc:
        raise InputError(path, f"{exc} (set the model's n_betas / n_expression / num_pca_comps to the pkl's)") from None


def params_from_prox_params(model, prox: dict, X_WC: np.ndarray | None = None,
                            path: str | os.PathLike | None = None) -> BodyParams:
    """BodyParams in W from a PROX pkl dict (ours or PROX's own fits), checked by
    ``pkl_body_params`` (errors name ``path``).

    The pkl's body is in the colour camera frame C (PROX); ``X_WC`` moves it to W (None:
    keep the pkl's frame).  A non-identity ``camera_rotation`` / ``camera_translation``
    (a PROX run with a free camera, never ours) is applied first, as PROX's projection
    does (``p = R v + t``).  Keys and hand handling: ``SmplxModel.params_from_prox``.
    """
    p = pkl_body_params(model, prox, path)
    X = np.eye(4)
    if "camera_rotation" in prox:
        X[:3, :3] = np.asarray(prox["camera_rotation"], float).reshape(3, 3)
    if "camera_translation" in prox:
        X[:3, 3] = np.asarray(prox["camera_translation"], float).reshape(3)
    if X_WC is not None:
        X = np.asarray(X_WC, float).reshape(4, 4) @ X
    if not np.allclose(X, np.eye(4)):
        p.global_rotation, p.translation = _frame_change(model, p, X)
    return p


__all__ = ["params_from_prox_params", "pkl_body_params", "smplx_prox_params"]
