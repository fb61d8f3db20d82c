"""Depth maps of many stack folders on a Dask cluster.

Each stack folder becomes one task that runs ``dualbracket.depth_to_folder`` (the whole
``dualbracket depth`` command: the pipeline and every output file) on a worker; the workers
write into the output folders themselves, and only the runs' summaries travel back. Dask's
distributed scheduler does the scheduling, retries and data locality; nothing here schedules.

On one machine (a LocalCluster of 2 worker processes)::

    python examples/dask_depth.py STACK_DIR... --out OUT_ROOT

On a cluster, start a scheduler and workers (``dask scheduler``, ``dask worker ADDRESS`` on
each machine, with dualbracket installed there and the stacks and OUT_ROOT on a shared file
system), then give its address; the code is the same::

    python examples/dask_depth.py STACK_DIR... --out OUT_ROOT --scheduler tcp://HOST:8786

Each task already uses every core of its worker (the Rust pipeline is parallel), so give
each worker one thread (``dask worker --nthreads 1``; LocalCluster below does the same).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
from typing import Any, Dict, List, Sequence


def depth_folder(stack_dir: str, out_dir: str, params: Dict[str, Any]) -> Dict[str, Any]:
    """One task: the depth command on one stack, run on a worker (dualbracket is imported
    there). Returns the run's summary (small and picklable); the maps are in out_dir."""
    import dualbracket

    return dualbracket.depth_to_folder(stack_dir, out_dir, **params)


def out_dirs_for(stacks: Sequence[str], out_root: str) -> List[str]:
    """An output folder per stack under out_root, named after the stack's folder."""
    names = [pathlib.Path(s).resolve().name for s in stacks]
    if len(set(names)) != len(names):
        raise ValueError("two stack folders share a name; their outputs would collide")
    return [str(pathlib.Path(out_root) / n) for n in names]


def map_depth(client, stacks: Sequence[str], out_root: str, **params: Any) -> List[Dict[str, Any]]:
    """Runs depth on every stack through `client` (any dask.distributed.Client) and returns
    the summaries in the order of `stacks`. A failed stack raises its exception here."""
    outs = out_dirs_for(stacks, out_root)
    # pure=False: a rerun is a new run (the files may have changed), not a cached result.
    futures = client.map(depth_folder, list(stacks), outs, [params] * len(outs), pure=False)
    return client.gather(futures)


def main(argv: Sequence[str] | None = None) -> int:
    from dask.distributed import Client, LocalCluster

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("stacks", nargs="+", help="stack folders")
    p.add_argument("--out", required=True, help="folder for one output folder per stack")
    p.add_argument("--scheduler", help="a running scheduler's address (default: a LocalCluster)")
    p.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes")
    p.add_argument("--method", default="dual", choices=["dual", "thesis"])
    p.add_argument("--force", action="store_true", help="replace earlier results")
    args = p.parse_args(argv)
    params = {"method": args.method, "force": args.force}
    if args.scheduler:
        client = Client(args.scheduler)
        cluster = None
    else:
        cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1)
        client = Client(cluster)
    try:
        for s in map_depth(client, args.stacks, args.out, **params):
            print(f"{s['stack']}: {s['unreliable_share']:.1%} unreliable -> {s['out_dir']}")
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
