#!/usr/bin/env python3
"""Dask: the shards of a `tagloop mc` batch as Dask tasks, then `tagloop mc merge`.

    python docs/mc/dask-shards.py --shards 16 --out mc-circle -- circle --runs 1000
    python docs/mc/dask-shards.py --scheduler tcp://HOST:8786 --shards 16 \\
        --out /shared/mc-circle -- circle --runs 1000 --sweep docs/mc/sweep-random.toml

Task I runs `tagloop mc ARGS --out OUT --shard I/K --json`; when all have finished, the
script runs `tagloop mc merge --json OUT` and prints its report. Without `--scheduler` the
tasks run on a `distributed.LocalCluster` bound to 127.0.0.1 (no dashboard); with it, on
that cluster's workers, which must all see OUT and have `tagloop` (`--tagloop PATH`). The
exit status is merge's (2: runs missing or duplicated). Needs `pip install dask distributed`.
"""
import argparse
import json
import subprocess
import sys


def run_shard(tagloop, mc_args, out, index, count):
    """One shard: `tagloop mc ... --shard I/K`; its `--json` report, or an error naming it."""
    cmd = [tagloop, "mc", *mc_args, "--out", out, "--shard", f"{index}/{count}", "--json"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"shard {index}/{count} failed ({p.returncode}): {' '.join(cmd)}\n{p.stderr}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shards", type=int, required=True, help="shard count K")
    ap.add_argument("--out", required=True, help="directory of the parts (seen by every worker)")
    ap.add_argument("--tagloop", default="tagloop", help="the tagloop binary on the workers")
    ap.add_argument("--scheduler", help="address of a running Dask scheduler (default: a LocalCluster)")
    ap.add_argument("--workers", type=int, default=2, help="LocalCluster workers (default 2)")
    ap.add_argument("mc_args", nargs=argparse.REMAINDER, help="-- then `tagloop mc` arguments")
    a = ap.parse_args()
    mc_args = a.mc_args[1:] if a.mc_args[:1] == ["--"] else a.mc_args
    if a.shards < 1:
        ap.error("--shards must be at least 1")

    from dask.distributed import Client, LocalCluster

    if a.scheduler:
        client, cluster = Client(a.scheduler), None
    else:
        # Threads, not processes: each task only waits on its tagloop process, which itself
        # runs its shard's simulations over all cores.
        cluster = LocalCluster(
            host="127.0.0.1",
            n_workers=a.workers,
            threads_per_worker=1,
            processes=False,
            protocol="tcp",
            scheduler_port=0,
            dashboard_address=None,
        )
        client = Client(cluster)
    try:
        futures = [
            client.submit(run_shard, a.tagloop, mc_args, a.out, i, a.shards, pure=False)
            for i in range(a.shards)
        ]
        shards = client.gather(futures)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    for s in shards:
        print(json.dumps({"shard": s}), file=sys.stderr)
    p = subprocess.run([a.tagloop, "mc", "merge", "--json", a.out], capture_output=True, text=True)
    sys.stderr.write(p.stderr)
    print(p.stdout.strip())
    sys.exit(p.returncode)


if __name__ == "__main__":
    main()
