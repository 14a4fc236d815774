"""ANNY shape calibration: population statistics of the 6 phenotype values, and stature.

Sources (read once, cached as a small npz in ``cache_dir("priors")``):

* ``anny/data/shape_calibration/{boys,girls}.pth`` (the anny wheel, NAVER, Apache-2.0; read
  with ``ptloader``, no torch).  Each file holds

  - ``morphological_age_mapping``: ANNY age anchors ``[0, .05, .215, .415, .67, .77, .83, 1]``
    <-> years ``[0, 1, 4, 11, 16, 18, 64, 110]`` (identical in both files; anny maps
    between them piecewise-linearly, extrapolating);
  - ``conditional_{height,weight,muscle,proportions}_distribution``: Beta(alpha, beta) of
    the phenotype value given ANNY age, as ``age_anchors`` / ``alpha_anchors`` /
    ``beta_anchors`` (height: 5 anchors up to age 0.67 = 16 y, the others 8 anchors up to
    1.0).  anny's ``SimpleShapeDistribution`` interpolates alpha and beta linearly in age,
    clamps outside the anchors, and picks the boys' table for gender <= 0.5, else the
    girls'.  Proportions are Beta(1, 1) (uniform) at every age.  Several weight and muscle
    Betas have alpha or beta < 1 (U-shaped, unbounded density at 0 or 1).

* Stature: measured on the ANNY rest mesh (A-pose, skin vertices only, max z - min z,
  metres) on the grid of ANNY's blend anchors (gender {0, 1}, age {-1/3, 0, 1/3, 2/3, 1},
  muscle and weight {0, .5, 1}, height {0, 1}, proportions {0, 1}: 360 shapes, ~1 s).
  Measured: stature is linear in the height value (at age 0.8, 1.3531 + 1.0879 h m male,
  1.2201 + 1.0882 h m female, to 0.1 mm over 11 values); age 2/3 -> 1 shortens it by
  ~3 cm; muscle and weight matter only together (both 1: +7 cm); proportions +-8 mm for
  women.  ``stature(shape)`` is the multilinear interpolation of that table over the same
  anchors (what the blend itself does); against the mesh it is within 1.5 mm (median
  0.9 mm) over 60 random shapes, children included.  Smooth inside the adult age box
  [0.67, 1] except at muscle / weight 0.5, where it has the blend's own kinks.

What we derive (``ShapeCalibration``):

* ``years(a)``: the age mapping as a monotone C1 cubic (Fritsch-Carlson / PCHIP) through the
  same anchors, instead of anny's piecewise-linear map (whose kinks at 18 y and 64 y sit in
  the middle of the adult range), extrapolated linearly with the end slopes.
* Moment-matched Gaussians of each conditional Beta: at every age anchor the mean
  ``alpha / (alpha + beta)``; between anchors a PCHIP through those means (C1); outside the
  anchors constant (as anny clamps; the height table is extended to age 1 with its last
  anchor, so its mean is flat and C1 at 0.67).  One standard deviation per phenotype, the
  root of the Beta variance ``alpha beta / ((alpha + beta)^2 (alpha + beta + 1))`` averaged
  over adults (18-65 y uniformly in years, as anny's sampler is uniform in years, mapped
  with anny's own linear age map and linear alpha/beta) and both sexes.  A constant std
  makes the Gaussian negative log-likelihood an exact least-squares residual (no
  ``log sigma(age)`` term that would push age toward broad distributions).

Shape order: ``[gender, age, muscle, weight, height, proportions]`` (0 male, 1 female).
"""

from __future__ import annotations

import importlib.metadata
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prox_drake.errors import ModelFileError
from prox_drake.paths import atomic_save_npz, cache_dir

CALIBRATION_FORMAT = 2
PHENOTYPES = ("muscle", "weight", "height", "proportions")  # the Beta-distributed values
SHAPE_INDEX = {"gender": 0, "age": 1, "muscle": 2, "weight": 3, "height": 4, "proportions": 5}
# ANNY's blend anchors per shape value (anny.py ``_ANCHORS``): the stature table's grid.
STATURE_ANCHORS = (
    np.array([0.0, 1.0]), np.array([-1 / 3, 0.0, 1 / 3, 2 / 3, 1.0]), np.array([0.0, 0.5, 1.0]),
    np.array([0.0, 0.5, 1.0]), np.array([0.0, 1.0]), np.array([0.0, 1.0]),
)  # fmt: skip
ADULT_YEARS = (18.0, 65.0)  # the adult population the std is pooled over


# ----------------------------------------------------------------------------- monotone cubic
def pchip_slopes(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Fritsch-Carlson derivatives at the knots (scipy's ``PchipInterpolator`` rule)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    h = np.diff(x)
    delta = np.diff(y) / h
    d = np.zeros_like(y)
    if len(x) == 2:
        return np.full(2, delta[0])
    for k in range(1, len(x) - 1):
        if delta[k - 1] * delta[k] > 0:
            w1, w2 = 2 * h[k] + h[k - 1], h[k] + 2 * h[k - 1]
            d[k] = (w1 + w2) / (w1 / delta[k - 1] + w2 / delta[k])

    def end(h0, h1, m0, m1):
        e = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
        if np.sign(e) != np.sign(m0):
            return 0.0
        if np.sign(m0) != np.sign(m1) and abs(e) > abs(3 * m0):
            return 3 * m0
        return e

    d[0] = end(h[0], h[1], delta[0], delta[1])
    d[-1] = end(h[-1], h[-2], delta[-1], delta[-2])
    return d


def hermite(x: np.ndarray, y: np.ndarray, d: np.ndarray, t: float, extrapolate: str = "constant"):
    """Value and derivative at ``t`` of the cubic Hermite spline (knots x, values y, slopes d).

    Outside the knots: ``"constant"`` (the end value, zero slope) or ``"linear"`` (the end
    value and slope)."""
    t = float(t)
    if t <= x[0] or t >= x[-1]:
        k = 0 if t <= x[0] else -1
        if extrapolate == "linear":
            return y[k] + d[k] * (t - x[k]), d[k]
        return y[k], 0.0
    i = int(np.clip(np.searchsorted(x, t) - 1, 0, len(x) - 2))
    h = x[i + 1] - x[i]
    s = (t - x[i]) / h
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    g00, g10, g01, g11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
    v = h00 * y[i] + h10 * h * d[i] + h01 * y[i + 1] + h11 * h * d[i + 1]
    dv = (g00 * y[i] + g01 * y[i + 1]) / h + g10 * d[i] + g11 * d[i + 1]
    return v, dv


def beta_moments(alpha, beta):
    """Mean and variance of Beta(alpha, beta)."""
    alpha, beta = np.asarray(alpha, float), np.asarray(beta, float)
    s = alpha + beta
    return alpha / s, alpha * beta / (s * s * (s + 1))


# ----------------------------------------------------------------------------- the calibration
@dataclass
class ShapeCalibration:
    """Smooth population statistics of ANNY's phenotype values (see the module docstring).

    Attributes:
        age_anchors, year_anchors: (8,) the wheel's ANNY age <-> years table.
        tables: ``"{sex}_{phenotype}_{age|alpha|beta}"`` -> the wheel's anchors (sex boys/girls).
        stature_corners: (2, 5, 3, 3, 2, 2) measured statures (m) on ``STATURE_ANCHORS``.
    """

    age_anchors: np.ndarray
    year_anchors: np.ndarray
    tables: dict
    stature_corners: np.ndarray

    def __post_init__(self):
        self._year_slopes = pchip_slopes(self.age_anchors, self.year_anchors)
        self._means, self._stds = {}, {}
        for p in PHENOTYPES:
            for sex in ("boys", "girls"):
                ages, mean = self._mean_knots(sex, p)
                self._means[sex, p] = (ages, mean, pchip_slopes(ages, mean))
            self._stds[p] = self._pooled_std(p)

    # -- age
    def years(self, age: float) -> tuple[float, float]:
        """Morphological age in years at ANNY age ``age`` and its derivative."""
        return hermite(self.age_anchors, self.year_anchors, self._year_slopes, age, "linear")

    def anny_age(self, years: float) -> float:
        """Inverse of ``years`` (bisection; monotone)."""
        lo, hi = -1 / 3, 1.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self.years(mid)[0] < years else (lo, mid)
        return 0.5 * (lo + hi)

    def _linear_years(self, years):
        return np.interp(years, self.year_anchors, self.age_anchors)

    # -- conditional phenotype distributions
    def _mean_knots(self, sex: str, p: str):
        ages = self.tables[f"{sex}_{p}_age"]
        mean, _ = beta_moments(self.tables[f"{sex}_{p}_alpha"], self.tables[f"{sex}_{p}_beta"])
        if ages[-1] < 1.0:  # anny clamps beyond the last anchor: make that explicit (flat, C1)
            ages, mean = np.append(ages, 1.0), np.append(mean, mean[-1])
        return ages, mean

    def beta_params(self, sex: str, p: str, age: float) -> tuple[float, float]:
        """anny's own conditional Beta at ``age``: alpha and beta linear in age, clamped."""
        ages = self.tables[f"{sex}_{p}_age"]
        return (float(np.interp(age, ages, self.tables[f"{sex}_{p}_alpha"])),
                float(np.interp(age, ages, self.tables[f"{sex}_{p}_beta"])))

    def _pooled_std(self, p: str) -> float:
        years = np.linspace(*ADULT_YEARS, 200)
        ages = self._linear_years(years)
        var = [beta_moments(*self.beta_params(sex, p, a))[1] for sex in ("boys", "girls") for a in ages]
        return float(np.sqrt(np.mean(var)))

    def mean(self, p: str, gender: float, age: float) -> tuple[float, float, float]:
        """Moment-matched mean of phenotype ``p`` given gender and age, blended linearly in
        gender between the boys' (0) and girls' (1) tables; returns (mean, d/dgender, d/dage)."""
        mb, db = hermite(*self._means["boys", p], age)
        mg, dg = hermite(*self._means["girls", p], age)
        return (1 - gender) * mb + gender * mg, mg - mb, (1 - gender) * db + gender * dg

    def std(self, p: str) -> float:
        """Pooled adult standard deviation of phenotype ``p``."""
        return self._stds[p]

    # -- stature
    def stature(self, shape: np.ndarray) -> tuple[float, np.ndarray]:
        """Standing height (m) of an ANNY shape and its gradient (6,): the multilinear
        interpolation of ``stature_corners`` over ANNY's own phenotype anchors (right-hand
        derivative at an interior anchor, zero slope outside the anchors, as the blend)."""
        shape = np.asarray(shape, float)
        table = self.stature_corners
        weights, dweights = [], []
        for k, anchors in enumerate(STATURE_ANCHORS):
            i, w, dw = _interval_weights(shape[k], anchors)
            table = np.take(table, [i, i + 1], axis=k)
            weights.append(w)
            dweights.append(dw)
        value = _contract(table, weights)
        grad = np.array([_contract(table, weights[:k] + [dweights[k]] + weights[k + 1:]) for k in range(6)])
        return float(value), grad

    def height_for_stature(self, stature: float, shape: np.ndarray) -> float:
        """The height value giving ``stature`` metres, the other values as in ``shape``
        (stature is linear in the height value)."""
        s = np.array(shape, float)
        s[4] = 0.0
        s0 = self.stature(s)[0]
        s[4] = 1.0
        return (stature - s0) / (self.stature(s)[0] - s0)


def _interval_weights(v: float, anchors: np.ndarray):
    """Interval index i and the linear weights (2,) and their derivatives (2,) of ``v``
    between ``anchors[i]`` and ``anchors[i + 1]`` (right-hand interval at an anchor; clamped)."""
    i = int(np.clip(np.searchsorted(anchors, v, side="right") - 1, 0, len(anchors) - 2))
    span = anchors[i + 1] - anchors[i]
    raw = (v - anchors[i]) / span
    t = float(np.clip(raw, 0.0, 1.0))
    dt = 1.0 / span if 0.0 <= raw <= 1.0 else 0.0
    return i, np.array([1 - t, t]), np.array([-dt, dt])


def _contract(table: np.ndarray, weights: list) -> float:
    for w in weights:
        table = np.tensordot(w, table, axes=(0, 0))
    return float(table)


# ----------------------------------------------------------------------------- reading and cache
def calibration_dir() -> Path:
    from prox_drake.body.anny import anny_package_dir

    return anny_package_dir() / "data" / "shape_calibration"


def read_wheel_tables(folder: Path | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """The wheel's age table and conditional Beta anchors (ptloader, no torch)."""
    import ptloader

    folder = calibration_dir() if folder is None else Path(folder)
    tables: dict[str, np.ndarray] = {}
    mapping = None
    for sex in ("boys", "girls"):
        path = folder / f"{sex}.pth"
        try:
            data = ptloader.load(str(path), weights_only=True)
            m = data["morphological_age_mapping"]
            this = (np.asarray(m["anny_age_anchors"], float), np.asarray(m["morphological_age_anchors"], float))
            for p in PHENOTYPES:
                dist = data[f"conditional_{p}_distribution"]
                for key in ("age", "alpha", "beta"):
                    tables[f"{sex}_{p}_{key}"] = np.asarray(dist[f"{key}_anchors"], float)
        except (OSError, KeyError, TypeError, ValueError) as exc:
            raise ModelFileError(path, f"cannot read the ANNY shape calibration ({exc.__class__.__name__}: {exc})") from None
        if mapping is not None and not all(np.array_equal(u, v) for u, v in zip(mapping, this)):
            raise ModelFileError(path, "boys' and girls' age mappings differ")
        mapping = this
    return mapping[0], mapping[1], tables


def _rest_stature(model, shape: np.ndarray) -> float:
    """max z - min z of the rest skin (contracting over the live blend coefficients only)."""
    from prox_drake.body.anny import phenotype_coefficients

    ids = model.surface_ids
    C, _ = phenotype_coefficients(shape, model._a["phenotype_mask"], with_jacobian=False)
    live = np.flatnonzero(C)
    v = model._template[ids] + np.tensordot(C[live], model._vertex_basis[live][:, ids], axes=(0, 0))
    return float(v[:, 2].max() - v[:, 2].min())


def measure_stature_corners(model) -> np.ndarray:
    """(2, 5, 3, 3, 2, 2) rest statures (m) on the grid of ``STATURE_ANCHORS``."""
    grid = np.stack(np.meshgrid(*STATURE_ANCHORS, indexing="ij"), axis=-1)
    flat = grid.reshape(-1, 6)
    return np.array([_rest_stature(model, s) for s in flat]).reshape(grid.shape[:-1])


def calibration_cache_path() -> Path:
    return cache_dir("priors") / f"anny-shape-calibration-{importlib.metadata.version('anny')}-f{CALIBRATION_FORMAT}.npz"


_CACHED: ShapeCalibration | None = None


def load_shape_calibration(model=None, path: Path | None = None) -> ShapeCalibration:
    """The calibration, from the project cache or built once (wheel tables + stature
    measurement on ``model``, default the process-wide ANNY model)."""
    global _CACHED
    if _CACHED is not None and path is None:
        return _CACHED
    path = calibration_cache_path() if path is None else Path(path)
    arrays = None
    if path.exists():
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile):  # a corrupt cache is rebuilt
            arrays = None
    shape = tuple(len(a) for a in STATURE_ANCHORS)
    if arrays is not None and (arrays.get("stature_corners", np.zeros(0)).shape != shape
                               or "age_anchors" not in arrays or "year_anchors" not in arrays):
        arrays = None
    if arrays is None:
        ages, years, tables = read_wheel_tables()
        if model is None:
            from prox_drake.body.anny import load_anny

            model = load_anny()
        arrays = {"age_anchors": ages, "year_anchors": years, "stature_corners": measure_stature_corners(model),
                  **{f"t_{k}": v for k, v in tables.items()}}
        atomic_save_npz(path, **arrays)
    cal = ShapeCalibration(
        age_anchors=arrays["age_anchors"], year_anchors=arrays["year_anchors"],
        tables={k[2:]: v for k, v in arrays.items() if k.startswith("t_")},
        stature_corners=arrays["stature_corners"],
    )
    if path == calibration_cache_path():
        _CACHED = cal
    return cal
