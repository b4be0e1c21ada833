"""vinejax.scale: datasets on a Ray cluster (one warm planner/detector per worker, atomic results,
a manifest that resumes). Sharding one batch over the local JAX devices is ``devices=`` on the
batched functions themselves (:mod:`vinejax.devices`).

    import ray
    from vinejax.scale import run_dataset
    ray.init()                                         # or ray.init(address="auto")
    summary = run_dataset("pipeline", "images/", "out/", workers=4)
"""

from vinejax.scale.cluster import DatasetRun, Summary, connect, run_dataset
from vinejax.scale.items import Item, Manifest, collect_items
from vinejax.scale.work import Worker

__all__ = ["DatasetRun", "Item", "Manifest", "Summary", "Worker", "collect_items", "connect",
           "run_dataset"]
