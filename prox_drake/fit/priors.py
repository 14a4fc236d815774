"""Anatomical pose prior and ANNY population shape prior (issue #9): fit terms, plain numpy.

Both follow the ``terms.Term`` pattern: ``residuals(state)`` returns ``s`` and ``ds/dx`` over
``variables(layout)``, and the solver's cost is ``weight * sum(s^2)``.

``AnatomicalPosePrior`` (linear residuals over the layout's ``pose.*`` variables: the
components of each body joint's local axis-angle vector, radians):

* deviation rows ``s = sqrt(w_dev) f_fn (rho_ref / rho_ja) (theta_ja - theta0_ja)`` for joint
  j and local axis a, with ``rho_ja`` the joint's range of motion on that axis, so a joint
  with a small range (twist, wrist deviation, knee ab/adduction) is stiffer than one with a
  large range (hip and knee flexion); ``f_fn`` an optional factor per anatomical function
  (flexion, twist, ab/adduction);
* chain rows ``s = sqrt(w_chain) rho_ref (d_ka - d_ja) / mean(rho_ja, rho_ka)`` for
  consecutive joints j, k of the spine and the neck (d = theta - theta0), so a bend spreads
  over the chain instead of concentrating in one bone;
* symmetry rows ``s = sqrt(w_sym) rho_ref (theta_La - m_a theta_Ra) / rho_La`` with the
  mirror ``m = (1, -1, -1)`` (a right-side axis-angle is the left one with y and z negated,
  ``synth/poses.py``; checked on ANNY's mesh in the tests); off by default (it would pull
  every asymmetric pose, e.g. reaching or walking, toward symmetry).

``rho_ref`` makes the weights comparable with the plain L2 ``terms.PosePrior``: it is chosen
so that ``mean(rho_ref^2 / rho^2) = 1`` over the model's body-joint components, hence a pose
deviating by the same angle on every body-joint component costs the same under both priors.

Ranges of motion (``rho = hi - lo`` per axis):

* ANNY: ``body/limits.py`` (AAOS, Greene & Heckman 1994; Soucie et al., Haemophilia 17
  (2011) 500-507; spine and neck totals shared over ANNY's 5 spine and 3 neck bones).  ANNY's
  local axes are the same anatomical functions on every joint: X flexion, Y twist about the
  bone, Z ab/adduction.
* SMPL-X: limits.py has no SMPL-X table, so the same literature ranges are carried over by
  anatomical correspondence.  SMPL-X local axes are the body axes (x left, y up, z forward,
  T-pose), so the functions permute: legs, spine, neck, head x flexion / y twist / z
  ab/adduction like ANNY; ankle x flexion, y (vertical) toe-in/out <- ANNY foot Z, z (forward)
  <- ANNY foot Y (ANNY's foot bone points forward); clavicle, shoulder and elbow (bones along
  x) x twist, y flexion, z ab/adduction; wrist (palm down in the T-pose) x twist, y deviation
  <- ANNY Z, z flexion <- ANNY X.  Chains: SMPL-X Spine1..3 take ANNY's per-bone spine range
  x 5/3 (the same total over 3 bones), Neck ANNY's neck01 range x 3; Head = ANNY head.  The
  toe joints (``L_Foot``/``R_Foot``) have no ANNY counterpart in the body set: they use the
  model's own ``joint_limits`` (``smplx_joint_limits``).  Any other joint: ``joint_limits``
  if the model has them, else ``PosePriorConfig.fallback_range``.

Neutral pose: ``"relaxed"`` (default) or ``"rest"`` (zeros).  Measured on ANNY (default
adult shape): the rest A-pose holds the upper arm (upperarm01 -> lowerarm01) 42.4 deg from
the vertical (elbows 41 deg bent, legs 6 deg); a local-Z rotation of 0.5 / 0.6 / 0.7 rad
brings it to 14.2 / 8.9 / 4.7 deg.  People stand, sit and lie with their arms hanging
(the synthetic benchmark draws 0.3-0.75 rad of this lowering in every pose family), so
``"relaxed"`` lowers both upper arms to ``relaxed_arm_angle`` (14 deg) from the vertical:
ANNY ``upperarm01`` Z by -0.496 rad (left; mirrored right); SMPL-X (T-pose, 90 deg)
``L_Shoulder`` z by -1.326 rad (mirrored right).  Everything else stays at rest.  Measured
on 30 synthetic poses of each family (``synth/poses.py``), the relaxed neutral lowers the
mean upper-arm deviation cost 2-12x (standing 0.012 -> 0.001, sitting 0.027 -> 0.008,
reaching 0.040 -> 0.024) and the whole deviation cost in every family.

``AnnyShapePrior`` (residuals over the free values of ANNY's 6 phenotype values
``[gender, age, muscle, weight, height, proportions]``, dimensionless; stature in metres):
Gaussian negative log-likelihoods written as residuals, ``s^2 = NLL - const``, i.e.
``s = (value - mean) / (sqrt(2) std)``, built from the wheel's shape calibration
(``body/shape_calibration.py``):

* age: a Gaussian on the morphological age in years (default 40 +- 15 y: adults;
  ``years(a)`` is the wheel's age table through a monotone C1 cubic), not a density in ANNY
  units (the log-Jacobian of the map is left out);
* muscle, weight, height, proportions: moment-matched Gaussians of the wheel's age-
  conditioned Betas (means smooth in age, blended linearly in gender between the boys' and
  girls' tables; one pooled adult std each).  Gaussians, not the exact Beta NLL, because
  several of the wheel's Betas have alpha or beta < 1 (weight at 64 y: Beta(0.31, 0.22) for
  men): their NLL is unbounded below at 0 or 1, so ``NLL - min`` is not a residual, and for
  alpha, beta > 1 the exact NLL is infinite on the box faces [0, 1];
* gender: known (``gender=0`` male, ``1`` female; std 0.05) or the moment-matched uniform
  (mean 0.5, std 1/sqrt(12));
* stature (optional, metres): ``(S(shape) - stature) / (sqrt(2) stature_std)`` with S the
  measured stature table (linear in the height value, within 1.5 mm of the mesh).

Every row is finite inside the box bounds and C1 in age (the age map and the means are
monotone cubics); the only kinks are ANNY's own blend kinks, in the stature row at muscle /
weight 0.5 (right-hand derivative there, as ``body/anny.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np

from prox_drake.body import FitLayout
from prox_drake.body.shape_calibration import PHENOTYPES, SHAPE_INDEX, ShapeCalibration, load_shape_calibration
from prox_drake.fit.state import FitState
from prox_drake.fit.terms import Term

_D = np.pi / 180.0
MIRROR = np.array([1.0, -1.0, -1.0])
FLEXION, TWIST, ABDUCTION = 0, 1, 2
ANNY_REST_ARM_ANGLE = 42.4 * _D  # measured: upper arm from the vertical in ANNY's A-pose
SMPLX_REST_ARM_ANGLE = 90.0 * _D  # SMPL-X T-pose


@dataclass(frozen=True)
class PosePriorConfig:
    """Sub-weights of ``AnatomicalPosePrior`` (the term's ``weight`` scales them all).

    Attributes:
        deviation: weight of the per-joint, per-axis rows around the neutral pose (1).
        function_scale: factor on the deviation rows per anatomical function (flexion,
            twist, ab/adduction); (1, 1, 1): the ranges of motion alone set the stiffness.
        chain: weight of the spine / neck difference rows (1).  A forward bend B put into
            one middle spine bone then costs 3 B^2/rho^2 (1 deviation + 2 chain rows) against
            B^2/(5 rho^2) spread evenly over the five (deviation rows alone: 1 against 1/5).
        symmetry: weight of the left/right mirror rows (0: off; e.g. 0.1 for symmetric
            activities).
        neutral: ``"relaxed"`` (arms hanging, see the module docstring) or ``"rest"``.
        relaxed_arm_angle: upper-arm angle from the vertical in the relaxed neutral (rad).
        fallback_range: range of motion (rad) of a joint with no known range.
        reference_range: ``rho_ref`` (rad); None: chosen so that mean(rho_ref^2/rho^2) = 1
            over the model's body-joint components.
    """

    deviation: float = 1.0
    function_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    chain: float = 1.0
    symmetry: float = 0.0
    neutral: str = "relaxed"
    relaxed_arm_angle: float = 14.0 * _D
    fallback_range: float = np.pi / 2
    reference_range: float | None = None


@dataclass(frozen=True)
class PoseStructure:
    """A model's anatomical pose structure.

    Attributes:
        rom: joint -> (3,) range of motion (rad) per local axis.
        function: joint -> (3,) anatomical function of each local axis (FLEXION, TWIST, ABDUCTION).
        chains: joint chains, parent to child (spine, neck).
        pairs: (left, right) joint names.
        body: the body joints ``rho_ref`` is normalised over.
        arm: (left, right) shoulder joint names, rest arm angle from the vertical (rad), the
            local axis that lowers the arm and the left side's lowering sign.
    """

    rom: dict
    function: dict
    chains: tuple
    pairs: tuple
    body: tuple
    arm: tuple


def anny_pose_structure(model) -> PoseStructure:
    from prox_drake.body.limits import anny_joint_limits

    lim = anny_joint_limits(model)
    rom = {name: b[:, 1] - b[:, 0] for name, b in lim.items()}
    function = {name: np.array([FLEXION, TWIST, ABDUCTION]) for name in rom}
    pairs = tuple((n, n[:-2] + ".R") for n in rom if n.endswith(".L") and n[:-2] + ".R" in rom)
    chains = (("spine05", "spine04", "spine03", "spine02", "spine01"), ("neck01", "neck02", "neck03", "head"))
    body = tuple(getattr(model, "body_joints", tuple(rom)))
    return PoseStructure(rom, function, chains, pairs, body, ("upperarm01.L", "upperarm01.R", ANNY_REST_ARM_ANGLE, 2, -1.0))


# SMPL-X joint part -> (ANNY joint, ANNY axis of SMPL-X x, y, z, range factor); see the module docstring.
_SMPLX_SIDED = {
    "Hip": ("upperleg01", (0, 1, 2)), "Knee": ("lowerleg01", (0, 1, 2)), "Ankle": ("foot", (0, 2, 1)),
    "Collar": ("clavicle", (1, 0, 2)), "Shoulder": ("upperarm01", (1, 0, 2)),
    "Elbow": ("lowerarm01", (1, 0, 2)), "Wrist": ("wrist", (1, 2, 0)),
}  # fmt: skip
_SMPLX_CENTRE = {
    "Spine1": ("spine05", 5 / 3), "Spine2": ("spine03", 5 / 3), "Spine3": ("spine01", 5 / 3),
    "Neck": ("neck01", 3.0), "Head": ("head", 1.0),
}  # fmt: skip


def smplx_pose_structure(model) -> PoseStructure:
    from prox_drake.body.limits import anny_joint_limits
    from prox_drake.body.smplx import BODY_JOINT_NAMES, smplx_joint_limits

    anny = {name: b[:, 1] - b[:, 0] for name, b in anny_joint_limits().items()}
    own = getattr(model, "joint_limits", None) or smplx_joint_limits()
    rom, function = {}, {}
    for name, (src, factor) in _SMPLX_CENTRE.items():
        rom[name], function[name] = anny[src] * factor, np.array([FLEXION, TWIST, ABDUCTION])
    for part, (src, perm) in _SMPLX_SIDED.items():
        for s in "LR":
            rom[f"{s}_{part}"] = anny[f"{src}.{s}"][list(perm)]
            function[f"{s}_{part}"] = np.array(perm)
    for s in "LR":
        b = own[f"{s}_Foot"]
        rom[f"{s}_Foot"], function[f"{s}_Foot"] = b[:, 1] - b[:, 0], np.array([FLEXION, TWIST, ABDUCTION])
    pairs = tuple((f"L_{p}", f"R_{p}") for p in (*_SMPLX_SIDED, "Foot"))
    chains = (("Spine1", "Spine2", "Spine3"), ("Neck", "Head"))
    return PoseStructure(rom, function, chains, pairs, tuple(BODY_JOINT_NAMES),
                         ("L_Shoulder", "R_Shoulder", SMPLX_REST_ARM_ANGLE, 2, -1.0))


def pose_structure(model) -> PoseStructure:
    """The anatomical structure of ``model`` (``"anny"`` or ``"smplx"``)."""
    if model.name == "anny":
        return anny_pose_structure(model)
    if model.name == "smplx":
        return smplx_pose_structure(model)
    raise ValueError(f"no anatomical pose structure for body model {model.name!r}")


def neutral_pose(model, config: PosePriorConfig = PosePriorConfig(), structure: PoseStructure | None = None) -> np.ndarray:
    """(J, 3) neutral local axis-angles: zeros (``"rest"``) or arms lowered (``"relaxed"``)."""
    structure = pose_structure(model) if structure is None else structure
    pose = np.zeros((model.n_joints, 3))
    if config.neutral == "rest":
        return pose
    if config.neutral != "relaxed":
        raise ValueError(f"unknown neutral {config.neutral!r}: 'relaxed' or 'rest'")
    left, right, rest_angle, axis, sign = structure.arm
    lower = rest_angle - config.relaxed_arm_angle
    pose[model.joint_index(left), axis] = sign * lower
    pose[model.joint_index(right), axis] = -sign * lower  # mirror: y and z negated
    return pose


def _split_pose_name(name: str) -> tuple[str, int]:
    """``"pose.upperarm01.L.z"`` -> ("upperarm01.L", 2)."""
    return name[5:-2], "xyz".index(name[-1])


@dataclass
class AnatomicalPosePrior(Term):
    """Anatomical pose prior (module docstring): deviation, chain and symmetry rows, linear
    in the pose variables (so the Jacobian is a constant matrix).

    Attributes:
        layout: the fit layout; its ``pose.*`` variables are the ones regularised.
        config: sub-weights (``PosePriorConfig``).
        neutral: (J, 3) neutral pose overriding ``config.neutral``, or None.
        weight: the term weight (a stage's ``pose_prior``).

    After construction: ``row_labels`` names every residual row, ``rom`` (n_vars,) the range
    of motion of each variable, ``reference_range`` the ``rho_ref`` used.
    """

    layout: FitLayout
    config: PosePriorConfig = field(default_factory=PosePriorConfig)
    neutral: np.ndarray | None = None
    weight: float = 1.0
    name: str = "prior pose anatomical"

    def __post_init__(self):
        model, cfg = self.layout.model, self.config
        st = pose_structure(model)
        own = getattr(model, "joint_limits", {}) or {}

        def rom_of(joint):
            if joint in st.rom:
                return np.asarray(st.rom[joint], float)
            if joint in own:
                return own[joint][:, 1] - own[joint][:, 0]
            return np.full(3, cfg.fallback_range)

        neutral = neutral_pose(model, cfg, st) if self.neutral is None else np.asarray(self.neutral, float)
        if cfg.reference_range is None:
            inv2 = np.concatenate([1.0 / rom_of(j) ** 2 for j in st.body])
            rho_ref = 1.0 / np.sqrt(np.mean(inv2))
        else:
            rho_ref = float(cfg.reference_range)
        self.reference_range = rho_ref
        self._vars = self.layout.variables_of("pose.")
        col = {}
        rom, theta0 = np.zeros(len(self._vars)), np.zeros(len(self._vars))
        for k, i in enumerate(self._vars):
            joint, axis = _split_pose_name(self.layout.names[i])
            col[joint, axis] = k
            rom[k] = rom_of(joint)[axis]
            theta0[k] = neutral[model.joint_index(joint), axis]
        self.rom = rom
        rows, labels = [], []  # (coefficients {col: c}, offset) per row

        if cfg.deviation > 0:
            fscale = np.asarray(cfg.function_scale, float)
            for (joint, axis), k in col.items():
                fn = st.function[joint][axis] if joint in st.function else axis
                c = np.sqrt(cfg.deviation) * fscale[fn] * rho_ref / rom[k]
                rows.append(({k: c}, c * theta0[k]))
                labels.append(f"deviation {joint}.{'xyz'[axis]}")
        if cfg.chain > 0:
            for chain in st.chains:
                for j, k in pairwise(chain):
                    for axis in range(3):
                        if (j, axis) in col and (k, axis) in col:
                            cj, ck = col[j, axis], col[k, axis]
                            c = np.sqrt(cfg.chain) * rho_ref / (0.5 * (rom[cj] + rom[ck]))
                            rows.append(({ck: c, cj: -c}, c * (theta0[ck] - theta0[cj])))
                            labels.append(f"chain {j}-{k}.{'xyz'[axis]}")
        if cfg.symmetry > 0:
            for left, right in st.pairs:
                for axis in range(3):
                    if (left, axis) in col and (right, axis) in col:
                        cl, cr = col[left, axis], col[right, axis]
                        c = np.sqrt(cfg.symmetry) * rho_ref / rom[cl]
                        rows.append(({cl: c, cr: -MIRROR[axis] * c}, 0.0))
                        labels.append(f"symmetry {left}/{right}.{'xyz'[axis]}")
        A = np.zeros((len(rows), len(self._vars)))
        b = np.zeros(len(rows))
        for r, (coeffs, offset) in enumerate(rows):
            for k, c in coeffs.items():
                A[r, k] += c
            b[r] = offset
        self._A, self._b = A, b
        self.row_labels = labels

    def variables(self, layout):
        return self._vars

    def residuals(self, state: FitState):
        return self._A @ state.x[self._vars] - self._b, self._A


# ----------------------------------------------------------------------------- shape
_SQRT2 = np.sqrt(2.0)
UNIFORM_STD = 1.0 / np.sqrt(12.0)


@dataclass
class AnnyShapePrior(Term):
    """Population prior on ANNY's phenotype values (module docstring); ``s^2 = NLL - const``.

    Rows: age, muscle, weight, height, proportions, gender, and stature when given.

    Attributes:
        layout: the fit layout of an ANNY model (its free shape values are the variables).
        age_years: (mean, std) of the age prior in years (default 40 +- 15: adults).
        gender: known gender (0 male, 1 female) or None.
        gender_std: std of the gender row; None: 0.05 if known, else 1/sqrt(12).
        stature: known standing height in metres, or None.
        stature_std: its std in metres (0.02).
        calibration: a ``ShapeCalibration`` (default: loaded from the project cache).
        base_shape: (6,) values of the shape entries the layout keeps fixed (default the
            model's default shape).  The term reads only ``state.x`` (solvers hand terms
            that do not pose the body a bare vector, ``blocks._XView``), so pass the stage's
            base shape when the layout frees only some values.
    """

    layout: FitLayout
    age_years: tuple[float, float] = (40.0, 15.0)
    gender: float | None = None
    gender_std: float | None = None
    stature: float | None = None
    stature_std: float = 0.02
    calibration: ShapeCalibration | None = None
    base_shape: np.ndarray | None = None
    weight: float = 1.0
    name: str = "prior shape anny"

    def __post_init__(self):
        model = self.layout.model
        if model.name != "anny" or model.n_shape != 6:
            raise ValueError("AnnyShapePrior needs an ANNY layout (6 phenotype values)")
        if self.calibration is None:
            self.calibration = load_shape_calibration(model)
        self._vars = np.arange(self.layout.shape_slice.start, self.layout.shape_slice.stop)
        base = model.default_shape if self.base_shape is None else self.base_shape
        self._base = np.array(base, dtype=float)
        self._gender0 = 0.5 if self.gender is None else float(self.gender)
        std = self.gender_std
        self._gender_std = (UNIFORM_STD if self.gender is None else 0.05) if std is None else float(std)
        self.row_labels = ["age", *PHENOTYPES, "gender"] + (["stature"] if self.stature is not None else [])

    def variables(self, layout):
        return self._vars

    def shape_residuals(self, shape: np.ndarray):
        """Residuals (m,) and their Jacobian (m, 6) with respect to the full shape."""
        cal = self.calibration
        shape = np.asarray(shape, float)
        g, a = shape[0], shape[1]
        rows, J = [], []
        mean_y, std_y = self.age_years
        y, dy = cal.years(a)
        c = 1.0 / (_SQRT2 * std_y)
        rows.append(c * (y - mean_y))
        J.append(np.eye(6)[1] * c * dy)
        for p in PHENOTYPES:
            k = SHAPE_INDEX[p]
            mu, dmu_g, dmu_a = cal.mean(p, g, a)
            c = 1.0 / (_SQRT2 * cal.std(p))
            rows.append(c * (shape[k] - mu))
            row = np.zeros(6)
            row[k], row[0], row[1] = c, -c * dmu_g, -c * dmu_a
            J.append(row)
        c = 1.0 / (_SQRT2 * self._gender_std)
        rows.append(c * (g - self._gender0))
        J.append(np.eye(6)[0] * c)
        if self.stature is not None:
            s, ds = cal.stature(shape)
            c = 1.0 / (_SQRT2 * self.stature_std)
            rows.append(c * (s - self.stature))
            J.append(c * ds)
        return np.array(rows), np.array(J)

    def residuals(self, state: FitState):
        shape = self._base.copy()
        shape[self.layout.shape_free] = state.x[self._vars]
        r, J = self.shape_residuals(shape)
        return r, J[:, self.layout.shape_free]

    def cost(self, shape: np.ndarray) -> float:
        """``sum(s^2)`` at a full shape (without the term weight)."""
        r, _ = self.shape_residuals(shape)
        return float(r @ r)
