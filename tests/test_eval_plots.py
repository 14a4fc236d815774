"""evaluate.py on a synthetic recording without ground truth, and the --plots figures."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from prox_drake.eval.evaluation import NOT_CONSECUTIVE
from prox_drake.eval.plots import plot_costs

REPO = Path(__file__).resolve().parent.parent
PYTHON = REPO / ".venv" / "bin" / "python"


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """A quick synthetic still recording (3 frames); its ground truth written as results 2 cm
    too low (so the feet penetrate the floor); copies of the dataset without ground truth and
    with only the recording's meta.json."""
    from prox_drake.synth.generate import SynthConfig, generate
    from prox_drake.viz.samples import results_from_ground_truth

    root = tmp_path_factory.mktemp("evalplots")
    ds = root / "dataset"
    generate(SynthConfig.quick(ds, seed=9, frames=3, depth=False, progress=False))
    rec = sorted(p.name for p in (ds / "ground_truth").iterdir())[0]
    results_from_ground_truth(ds, root / "out", rec, offset=(0.0, 0.0, -0.02))
    no_gt = root / "no_gt"
    shutil.copytree(ds, no_gt, ignore=shutil.ignore_patterns("ground_truth", "recordings"))
    meta_only = root / "meta_only"
    shutil.copytree(no_gt, meta_only)
    (meta_only / "ground_truth" / rec).mkdir(parents=True)
    shutil.copy(ds / "ground_truth" / rec / "meta.json", meta_only / "ground_truth" / rec / "meta.json")
    return {"root": root, "ds": ds, "rec": rec, "out": root / "out", "no_gt": no_gt, "meta_only": meta_only}


def _run(*args):
    return subprocess.run([str(PYTHON), str(REPO / "programs" / "evaluate.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def _assert_png(path: Path) -> None:
    img = cv2.imread(str(path))
    assert img is not None and img.size > 0 and img.shape[0] > 100 and img.shape[1] > 100, path
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 1, f"{path} is a single colour"


def test_without_ground_truth_prints_physical_metrics_and_writes_plots(synthetic):
    plots, js = synthetic["root"] / "plots", synthetic["root"] / "nogt.json"
    proc = _run("--results", synthetic["out"], "--dataset", synthetic["no_gt"], "--plots", plots, "--json", js)
    assert proc.returncode == 0, proc.stderr
    assert "physical metrics only" in proc.stdout
    header = next(line for line in proc.stdout.splitlines() if line.startswith("| method"))
    assert "pen. deepest mm" in header and "frames in contact" in header and "jitter" in header
    assert "PJE" not in header
    s = json.loads(js.read_text())["methods"]["out"]["summary"]
    assert s["n_frames"] == 3 and s["pje"] is None
    assert s["pen_max_mm"] == pytest.approx(20.0, abs=8.0)  # the body 2 cm below its ground truth
    assert s["contact_frames"] == 1.0 and 0.0 < s["contact_share"] < 0.5
    # Without meta.json the still recording's names look like a 30 fps video: jitter is a number.
    assert s["jitter"] is not None and s["jitter_note"] is None
    written = sorted((plots / synthetic["rec"]).glob("*.png"))
    assert [p.name for p in written] == ["per_frame.png"]  # no ground truth, no solve metadata
    for p in written:
        _assert_png(p)


def test_still_recording_meta_gives_no_jitter(synthetic):
    proc = _run("--results", synthetic["out"], "--dataset", synthetic["meta_only"])
    assert proc.returncode == 0, proc.stderr
    row = next(line for line in proc.stdout.splitlines() if line.startswith("| out |"))
    assert row.count(NOT_CONSECUTIVE) == 2  # jitter and skating


def test_with_ground_truth_from_config_json_and_per_joint_plot(synthetic):
    plots = synthetic["root"] / "plots_gt"
    proc = _run("--results", synthetic["out"], "--plots", plots)  # dataset from OUT/<rec>/config.json
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("| method | frames | PJE mm") and "frames in contact" in lines[0]
    assert lines[2].startswith("| out | 3 | 20.0 | 20.0 |")  # shifted 2 cm: PJE = V2V = 20 mm
    assert NOT_CONSECUTIVE in lines[2]  # the generator's meta.json: a still recording
    for name in ("per_frame.png", "per_joint.png"):
        _assert_png(plots / synthetic["rec"] / name)


def test_cost_plot_from_stage_history(tmp_path):
    def stages(scale):
        return [{"stage": name, "cost_terms": {"E_J keypoints": scale * c, "prior pose": 1.0}, "max_violation": 0.0,
                 "history": {"cost": list(scale * c * np.geomspace(10, 1, 6)), "violation": [1e-2, 1e-3, 0, 0, 0, 0]}}
                for name, c in (("camera", 500.0), ("body", 80.0), ("scene", 60.0))]

    path = plot_costs({"gn": {f"f{i}": stages(1 + i) for i in range(3)},
                       "other": {"f0": [dict(s, history=None) for s in stages(2)]}}, tmp_path / "costs.png", "rec")
    _assert_png(path)
    assert plot_costs({"gn": {}}, tmp_path / "none.png") is None and not (tmp_path / "none.png").exists()


def test_benchmark_figures_from_results_md(tmp_path):
    proc = subprocess.run([str(PYTHON), str(REPO / "benchmarks" / "plot_results.py"), "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    for name in ("bench_sequence_scaling.png", "bench_priors_ablation.png"):
        _assert_png(tmp_path / name)
    # The committed figures are the ones RESULTS.md embeds.
    text = (REPO / "benchmarks" / "RESULTS.md").read_text()
    for name in ("bench_sequence_scaling.png", "bench_priors_ablation.png"):
        assert f"](../docs/figures/{name})" in text and (REPO / "docs" / "figures" / name).is_file()
