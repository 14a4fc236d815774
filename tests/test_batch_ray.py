"""The Ray executor on a local Ray instance (no external cluster): the same results as the local
process pool, scenes shipped through the object store, and Ray's own retries for exceptions and
dead workers."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from prox_drake.batch import BatchSpec, LocalExecutor, RayExecutor, plan_tasks, read_manifest, run_batch
from prox_drake.batch import faults
from prox_drake.fit.config import FitConfig, SolverConfig, default_stages
from prox_drake.io import ProxDataset, read_frame_result, result_frames

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def ray_local():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from prox_drake.synth.generate import SynthConfig, generate

    root = tmp_path_factory.mktemp("batch_syn")
    generate(SynthConfig.quick(root, seed=9, frames=4, depth=False, progress=False))
    return root


def _rgb_config() -> FitConfig:
    # Fit time of scene modes depends a lot on the frame (active-set rounds inside furniture), so
    # the comparison fits rgb with two short stages; the scene path is checked separately below.
    st = default_stages()
    return FitConfig(mode="rgb", solver=SolverConfig(name="gn"),
                     stages=(replace(st[0], gn_iterations=10), replace(st[1], gn_iterations=10)))


def test_ray_results_equal_local_results(dataset, tmp_path, ray_local):
    ds = ProxDataset(dataset)
    (rec,) = ds.recordings()
    tasks = plan_tasks(ds, [rec], None, chunk_size=2)
    assert len(tasks) == 2
    outs = {}
    for name, executor in (("local", LocalExecutor(2)), ("ray", RayExecutor())):
        spec = BatchSpec(str(dataset), str(tmp_path / name), _rgb_config())
        summary = run_batch(spec, tasks, executor, progress=False)
        executor.close()
        assert summary.failed == [] and summary.frames_fitted == 4, summary.lines()
        m = read_manifest(spec.out)
        assert m["batch"]["executor"] == name and m["counts"]["done"] == 2
        outs[name] = spec.out
    frames = result_frames(outs["local"], rec)
    assert frames == result_frames(outs["ray"], rec) == ds.frames(rec)
    for frame in frames:
        a = read_frame_result(outs["local"], rec, frame)
        b = read_frame_result(outs["ray"], rec, frame)
        np.testing.assert_allclose(b.vertices, a.vertices, atol=1e-5)
        np.testing.assert_allclose(b.joints, a.joints, atol=1e-5)
    assert ray.is_initialized()  # the executor did not shut down a Ray it did not start

    # A rerun on Ray dispatches nothing: every task is skipped.
    summary = run_batch(BatchSpec(str(dataset), outs["ray"], _rgb_config()), tasks, RayExecutor(), progress=False)
    assert summary.skipped == [t.task_id for t in tasks] and summary.frames_fitted == 0


def test_ray_retries_dead_workers_and_exceptions(dataset, tmp_path, ray_local):
    ds = ProxDataset(dataset)
    tasks = plan_tasks(ds, ds.recordings(), None, chunk_size=1)
    spec = BatchSpec(str(dataset), str(tmp_path / "o"), FitConfig(mode="rgb"))
    summary = run_batch(spec, tasks[:2], RayExecutor(), retries=1, progress=False, task_fn=faults.die_first)
    assert summary.failed == [] and summary.frames_fitted == 2
    summary = run_batch(spec, tasks[2:3], RayExecutor(), retries=1, progress=False, task_fn=faults.raise_first)
    assert summary.failed == [] and summary.frames_fitted == 1
    summary = run_batch(spec, tasks[3:], RayExecutor(), retries=1, progress=False, task_fn=faults.always_raise)
    assert summary.failed == [tasks[3].task_id]
    record = read_manifest(spec.out)["tasks"][tasks[3].task_id]
    assert record["status"] == "failed" and "injected permanent failure" in record["error"]
    assert len(list((tmp_path / "o" / ".faults").iterdir())) == 4  # every task ran


def _scene_probe(spec, ref_or_none, points):
    """On a worker: the scene bundle as run_task would build it, queried at ``points``."""
    from prox_drake.batch import worker

    ds = worker.dataset(spec.dataset)
    bundle = worker.scene(ds, ds.scene_of(ds.recordings()[0]), ref_or_none)
    return bundle.sdf.query(points), bundle.surface.closest(points)[0]


def test_scene_sdf_through_the_object_store(dataset, tmp_path, ray_local):
    from prox_drake.batch import prepare_scene
    from prox_drake.fit.run import load_scene_for

    ds = ProxDataset(dataset)
    name = ds.scene_of(ds.recordings()[0])
    payload = prepare_scene(ds, name, progress=False)
    ref = RayExecutor().share(payload)
    spec = BatchSpec(str(dataset), str(tmp_path / "o"), FitConfig(mode="prox"))
    on_disk = load_scene_for(ds, name, progress=False)
    points = np.random.default_rng(0).uniform(on_disk.sdf.bbox_min, on_disk.sdf.bbox_max, (200, 3))
    import sys

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests/
    sdf_ray, dist_ray = ray.get(ray.remote(_scene_probe).remote(spec, ref, points))
    np.testing.assert_array_equal(sdf_ray, on_disk.sdf.query(points))
    np.testing.assert_array_equal(dist_ray, on_disk.surface.closest(points)[0])
