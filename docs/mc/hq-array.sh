#!/bin/bash
# HyperQueue task array: 16 tasks with HQ_TASK_ID 0..15; the shard count is passed with
# --shard-count (or set TAGLOOP_SHARD_COUNT in the tasks' environment).
set -euo pipefail
hq submit --array 0-15 --cpus 2 -- tagloop mc circle --runs 1000 --shard-count 16 --out "$PWD/mc-circle"
# then, when the job has finished (`hq job wait last`): tagloop mc merge "$PWD/mc-circle"
