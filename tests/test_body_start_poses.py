"""Seated start poses put the knees forward of the hips at hip height, on both body models."""

import numpy as np
import pytest

from prox_drake.body import BODY25_NAMES, load_body_model
from prox_drake.body.smplx import SmplxModel
from prox_drake.body.smplx_synthetic import write_fake_smplx
from prox_drake.body.start_poses import start_pose

_I = {n: i for i, n in enumerate(BODY25_NAMES)}


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    path = write_fake_smplx(tmp_path_factory.mktemp("smplx") / "SMPLX_FAKE.npz", 400, seed=1)
    return {"anny": load_body_model("anny"), "smplx": SmplxModel(path)}


@pytest.mark.parametrize("which", ["anny", "smplx"])
def test_sit_start_flexes_hips_and_knees_forward(models, which):
    model = models[which]
    p = model.rest_params()
    p.pose = start_pose(model, "sit")
    kp = model.forward(p).keypoints
    fwd, up = model.body_forward, model.body_up
    for side in "LR":
        hip, knee, ankle = kp[_I[f"{side}Hip"]], kp[_I[f"{side}Knee"]], kp[_I[f"{side}Ankle"]]
        thigh = knee - hip
        length = np.linalg.norm(thigh)
        assert thigh @ fwd > 0.85 * length  # the thigh points forward (flexion, not extension)
        assert abs(thigh @ up) < 0.3 * length  # about horizontal
        shin = ankle - knee
        assert shin @ up < -0.85 * np.linalg.norm(shin)  # the shin hangs down


def test_stand_is_rest_and_unknown_name_is_refused(models):
    model = models["anny"]
    assert not start_pose(model, "stand").any()
    with pytest.raises(ValueError, match="unknown start pose"):
        start_pose(model, "kneel")
