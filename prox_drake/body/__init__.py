"""Body models: one numpy LBS core with analytic Jacobians, ANNY (default) and SMPL-X backends."""

from prox_drake.body.layout import FitLayout, LayoutSpec, default_layout_spec
from prox_drake.body.model import BODY25_NAMES, CONTACT_PARTS, BodyModel, BodyOutput, BodyParams


def load_body_model(name: str = "anny", model_path=None, **kwargs) -> BodyModel:
    """Load a body model by name: ``"anny"`` (default, open) or ``"smplx"`` (user's file).

    Args:
        name: "anny" or "smplx".
        model_path: for SMPL-X, the user's ``SMPLX_*.npz`` / ``.pkl`` file.
        kwargs: backend options (SMPL-X: ``num_pca_comps``, ``flat_hand_mean``, ...).
    """
    if name == "anny":
        from prox_drake.body.anny import load_anny

        return load_anny()
    if name == "smplx":
        from prox_drake.body.smplx import SmplxModel

        if model_path is None:
            raise ValueError("the SMPL-X body model needs --model-path to the user's SMPLX_*.npz file")
        return SmplxModel(model_path, **kwargs)
    raise ValueError(f"unknown body model {name!r} (choose 'anny' or 'smplx')")


__all__ = [
    "BODY25_NAMES", "CONTACT_PARTS", "BodyModel", "BodyOutput", "BodyParams", "FitLayout", "LayoutSpec", "default_layout_spec",
    "load_body_model",
]  # fmt: skip
