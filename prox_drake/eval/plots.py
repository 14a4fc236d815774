"""PNG figures of an evaluation report and of the fits' solve history (matplotlib, Agg backend).

``write_plots(report, out_dir)`` writes, for every recording of the report::

    <out_dir>/<rec>/per_frame.png   per frame: V2V and PJE (mm; with ground truth), deepest
                                    penetration (mm) and contact share (share of vertices within
                                    2 cm of the scene), one line per method, over the frame number
    <out_dir>/<rec>/per_joint.png   mean error per BODY_25 keypoint (mm; with ground truth), one
                                    bar per method
    <out_dir>/<rec>/costs.png       cost per stage (median over frames of each stage's final
                                    total cost) and per Gauss-Newton iteration of the median frame
                                    (total cost and largest constraint violation, stages in
                                    order), from the results' ``meta_stages_json``

A figure whose data is absent (no ground truth, no scene, no solve metadata) is not written.
Figures are small (about 100 dpi, 8 x 3-6 inches).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from prox_drake.body.model import BODY25_NAMES
from prox_drake.eval.evaluation import frame_numbers
from prox_drake.io.results import read_frame_result, result_frames

DPI = 100


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, dpi=DPI, format="png")
    os.replace(tmp, path)
    return path


def _series(per_frame: dict, key: str) -> tuple[np.ndarray, np.ndarray]:
    frames = sorted(per_frame)
    x = np.asarray(frame_numbers(frames), dtype=float)
    y = np.array([np.nan if per_frame[f].get(key) is None else float(per_frame[f][key]) for f in frames])
    return x, y


def plot_per_frame(methods: dict[str, dict], path: str | os.PathLike, title: str = "") -> Path | None:
    """Per-frame curves of one recording: ``methods`` maps a name to its ``per_frame[rec]``
    dict (frame -> metrics).  Panels: V2V/PJE (mm) where present, deepest penetration (mm),
    contact share.  Returns the path, or None when there is nothing to plot."""
    panels = []
    if any(r.get("v2v") is not None or r.get("pje") is not None for pf in methods.values() for r in pf.values()):
        panels.append(("error", "error (mm)"))
    if any(r.get("pen_max_mm") is not None for pf in methods.values() for r in pf.values()):
        panels += [("pen_max_mm", "deepest penetration (mm)"), ("contact_share", "contact share")]
    if not panels:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.2 * len(panels) + 0.6), sharex=True, squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (key, label) in zip(axes[:, 0], panels):
        for i, (name, pf) in enumerate(methods.items()):
            c = colors[i % len(colors)]
            if key == "error":
                for metric, style in (("v2v", "-"), ("pje", "--")):
                    x, y = _series(pf, metric)
                    if np.any(np.isfinite(y)):
                        ax.plot(x, y, style, color=c, marker=".", label=f"{name} {metric.upper()}")
            else:
                x, y = _series(pf, key)
                ax.plot(x, y, "-", color=c, marker=".", label=name)
        if key == "pen_max_mm":
            ax.axhline(10.0, color="grey", lw=0.8, ls=":", label="1 cm")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    axes[-1, 0].set_xlabel("frame number")
    if title:
        axes[0, 0].set_title(title, fontsize=9)
    fig.tight_layout()
    out = _save(fig, Path(path))
    plt.close(fig)
    return out


def plot_per_joint(methods: dict[str, dict], path: str | os.PathLike, title: str = "") -> Path | None:
    """Mean error per BODY_25 keypoint (mm) over the frames of ``methods`` (name -> per_frame
    dict with ``joint_errors_mm``), one bar per method; None without 25-joint errors."""
    means = {}
    for name, pf in methods.items():
        rows = [r["joint_errors_mm"] for r in pf.values() if r.get("joint_errors_mm") is not None]
        rows = [r for r in rows if len(r) == len(BODY25_NAMES)]
        if rows:
            means[name] = np.mean(np.asarray(rows, float), axis=0)
    if not means:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.2))
    width = 0.8 / len(means)
    idx = np.arange(len(BODY25_NAMES))
    for i, (name, m) in enumerate(means.items()):
        ax.bar(idx + (i - (len(means) - 1) / 2) * width, m, width, label=name)
    ax.set_xticks(idx)
    ax.set_xticklabels(BODY25_NAMES, rotation=70, fontsize=7)
    ax.set_ylabel("mean error (mm)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    out = _save(fig, Path(path))
    plt.close(fig)
    return out


def stage_records(results_dir: str | os.PathLike, rec: str) -> dict[str, list[dict]]:
    """``{frame: stages}`` from each result's ``meta_stages_json`` (per stage: ``stage``,
    ``cost_terms``, ``max_violation``, optional ``history`` {"cost", "violation"} per
    iteration); frames without it are left out."""
    out = {}
    for frame in result_frames(results_dir, rec):
        try:
            meta = read_frame_result(results_dir, rec, frame, with_pkl=False).metadata
            stages = json.loads(meta["stages_json"]) if "stages_json" in meta else None
        except Exception:  # a broken result is the evaluator's to report, not the plot's
            continue
        if stages:
            out[frame] = stages
    return out


def _stage_total(stage: dict) -> float:
    return float(sum(stage.get("cost_terms", {}).values()))


def plot_costs(methods: dict[str, dict[str, list[dict]]], path: str | os.PathLike, title: str = "") -> Path | None:
    """Cost per stage and per iteration: ``methods`` maps a name to ``stage_records(...)``.

    Left: each stage's final total cost, median over frames (bars, log scale).  Right: the
    median frame's (median final cost) total cost and largest violation per Gauss-Newton
    iteration, the stages one after the other (dotted lines at the stage boundaries); stages
    without a history (SNOPT, IPOPT, L-BFGS) show their final value only.  None without data."""
    methods = {n: m for n, m in methods.items() if m}
    if not methods:
        return None
    plt = _pyplot()
    from matplotlib.ticker import NullFormatter

    fig, axes = plt.subplots(2, 2, figsize=(10, 5.5), gridspec_kw={"width_ratios": [1, 1.6]})
    gs = axes[0, 0].get_gridspec()
    for ax in axes[:, 0]:
        ax.remove()
    ax_stage = fig.add_subplot(gs[:, 0])
    ax_cost, ax_viol = axes[0, 1], axes[1, 1]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    order: list[str] = []
    for recs in methods.values():
        for stages in recs.values():
            for s in stages:
                if s["stage"] not in order:
                    order.append(s["stage"])
    width = 0.8 / len(methods)
    for i, (name, recs) in enumerate(methods.items()):
        c = colors[i % len(colors)]
        med = []
        for stage in order:
            vals = [_stage_total(s) for stages in recs.values() for s in stages if s["stage"] == stage]
            med.append(np.median(vals) if vals else np.nan)
        ax_stage.barh(np.arange(len(order)) + (i - (len(methods) - 1) / 2) * width, np.maximum(med, 1e-9), width,
                      color=c, label=name)
        frames = sorted(recs, key=lambda f: _stage_total(recs[f][-1]))
        frame = frames[len(frames) // 2]
        k, bounds = 0, []
        for s in recs[frame]:
            hist = s.get("history") or {"cost": [_stage_total(s)], "violation": [s.get("max_violation", 0.0)]}
            x = k + np.arange(len(hist["cost"]))
            ax_cost.plot(x, np.maximum(hist["cost"], 1e-9), "-", color=c, marker=".", ms=3,
                         label=f"{name}: {frame}" if not bounds else None)
            ax_viol.plot(x, np.maximum(hist["violation"], 1e-9), "-", color=c, marker=".", ms=3)
            if i == 0:  # stage names along the top of the first method's segments
                ax_cost.annotate(s["stage"], (k, 1.0), xycoords=("data", "axes fraction"), fontsize=6,
                                 rotation=90, va="top", ha="left", color="dimgrey")
            k += len(hist["cost"])
            bounds.append(k - 0.5)
        for b in bounds[:-1]:
            ax_cost.axvline(b, color=c, ls=":", lw=0.7)
            ax_viol.axvline(b, color=c, ls=":", lw=0.7)
    ax_stage.set_yticks(np.arange(len(order)))
    ax_stage.set_yticklabels(order, fontsize=7)
    ax_stage.invert_yaxis()
    ax_stage.set_xscale("log")
    ax_stage.xaxis.set_minor_formatter(NullFormatter())
    ax_stage.set_xlabel("final cost per stage (median over frames)")
    ax_stage.legend(fontsize=7)
    for ax, label in ((ax_cost, "total cost"), (ax_viol, "max violation (0 at 1e-9)")):
        ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    ax_cost.legend(fontsize=7)
    ax_viol.set_xlabel("iteration (stages in order; median frame)")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    out = _save(fig, Path(path))
    plt.close(fig)
    return out


def write_plots(report: dict, out_dir: str | os.PathLike) -> list[Path]:
    """Write every figure of the module docstring for each recording of ``report`` (from
    ``evaluation.evaluate``) under ``out_dir/<rec>/``; returns the paths written."""
    out_dir = Path(out_dir)
    recordings = sorted({rec for m in report["methods"].values() for rec in m["per_frame"]})
    written = []
    for rec in recordings:
        per_frame = {name: m["per_frame"][rec] for name, m in report["methods"].items() if rec in m["per_frame"]}
        written.append(plot_per_frame(per_frame, out_dir / rec / "per_frame.png", rec))
        written.append(plot_per_joint(per_frame, out_dir / rec / "per_joint.png", rec))
        stages = {name: stage_records(m["results"], rec) for name, m in report["methods"].items() if "results" in m}
        written.append(plot_costs(stages, out_dir / rec / "costs.png", rec))
    return [p for p in written if p is not None]
