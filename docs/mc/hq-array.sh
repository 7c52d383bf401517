#!/bin/bash
# HyperQueue task array: 16 tasks with HQ_TASK_ID 0..15; the shard count is passed with
# --shard-count (or set TAGLOOP_SHARD_COUNT in the tasks' environment).
#
# Needs the `hq` binary (a HyperQueue release from its GitHub page, or a cluster's module)
# with a running server (`hq server start`) and workers (`hq worker start`): the PyPI
# package `hyperqueue` ships only the Python API, which talks to that same server. The same
# batch through the Python API, one task per shard:
#
#   from hyperqueue import Client, Job
#   job = Job()
#   for i in range(16):
#       job.program(args=["tagloop", "mc", "circle", "--runs", "1000",
#                         "--shard", f"{i}/16", "--out", "/shared/mc-circle"])
#   client = Client()                      # the server directory of `hq server start`
#   client.wait_for_jobs([client.submit(job)])
#   # then: tagloop mc merge /shared/mc-circle
set -euo pipefail
hq submit --array 0-15 --cpus 2 -- tagloop mc circle --runs 1000 --shard-count 16 --out "$PWD/mc-circle"
# then, when the job has finished (`hq job wait last`): tagloop mc merge "$PWD/mc-circle"
