"""Batched, sharded, resumable evaluation of an `experiment.Experiment` (Sec. VI).

For every (task, method) cell, trials run in batches: one compiled program per cell,
``jit(shard_map(vmap(run_episode)))``, with the trial axis sharded over every device JAX
sees (`trial_mesh`, a ``NamedSharding`` on the ``"trials"`` axis). Each device runs its own
slice of the batch; on several processes (``jax.distributed``) the mesh spans all of them
and each process feeds and reads only its addressable shards.

Lanes, not batches: a cell keeps ``batch_size`` lanes busy. The trials of the lanes advance by
segments of at most ``segment_actions`` actions (`episode.continue_episode`, vmapped and sharded
like the whole episode); after each segment the finished trials are written and their lanes are
refilled with the next seeds, so a batch never waits for its slowest trial (a lock-stepped batch
of 16 trials with one at the 300-step cap would run 300 actions for all 16). Cutting episodes
into segments changes no result: `run_batch` (whole episodes) gives the same trials. A lane
whose trial has ended (and none is left to take it) asks its engine for blocked pushes only
(`episode.PARKED_PUSHER`), which MuJoCo C, Box2D and Warp's compaction do not simulate: there
a cell's last trials, and the slowest trials of `run_batch`, pay the physics of the lanes still
busy only (the idle lanes' search bookkeeping runs on).

Cells that share lanes: with ``run(..., mix_tasks=True)`` (``pushsort eval --mix-tasks``) a method's
tasks of one scene layout, physics and eps (Table I's 20 cubes of 2, 3 and 4 classes) run in one
batch, their seeds taking turns in its queue, instead of a batch each: ``--batch-size 300`` holds
three cells of 100 trials at once, where a GPU plans more trials a second than in batches of 100.
The batch plans with the largest class count; g(x) and Sorted(x) leave a class without objects
out, so a 2-class trial is the trial it is alone, to float rounding (tests/test_mixed_tasks.py). Tasks
that differ only in their obstacle count (1 or more: Fig. 6's 1, 2 and 3) mix too: the batch's world has
the most slots and a scene's spare ones are parked far away (`world.shared_layout`), which leaves its
pushes and rewards as they are (tests/test_obstacle_slots.py).
Its lines name the batch's tasks (``batch_tasks``), and its checkpoint is the batch's, not a cell's;
the trials in flight of a cell's own checkpoint (a run without mixing) continue in the batch, and so do
an earlier batch's once one of its cells is done (the same command then forms a batch of the tasks left).

Results are one JSON line per finished trial in ``OUT/results.jsonl`` (``results.p<k>.jsonl``
for process k of several), appended and fsynced as trials finish. A line holds the trial's outcome,
g(x) after every action (``rewards``), each search's improvement, the executed ``actions`` and the end
state (``final_object_poses``, ``final_pusher_pose``): enough to replay the trial on the executing
engine and draw it (studies/_tools/replay.py), wherever it ran. After every segment the
trials in flight are saved to ``OUT/inflight-<cell>.npz`` (``inflight-<cell>.p<k>.npz``; one file
per (task, method) cell or batch of cells, so a run of other cells leaves them be), atomically. A killed
or time-budgeted run resumes: trials on file are skipped, trials in flight continue from
their last segment, a torn last line is cut off, and nothing is written twice. One run writes
to a folder at a time: it holds ``OUT/eval.lock`` (`lock.OutDirLock`, a flock that goes with
the process), and a second run there is refused (`errors.OutDirLocked`) before it writes anything.
The scenes a run draws (`scene.sample_scene`, 0.3-0.6 s of one core each) are kept in
``OUT/scenes-<distribution hash>.json`` and read by every later run on the folder.
``OUT/experiment.json`` pins the config hash; a directory holding another config's results
is refused before any work starts. `summarize` merges every process's lines. A cell equal to a
cell of another folder (`adopt.cell_key`: the same task, method, physics, engine and policy file)
can take that folder's trials instead of running them again (`adopt`, ``pushsort eval --adopt``).

Timing: the lanes run in lock step (one vmapped loop), so ``planning_seconds_per_action`` of a
trial is the mean, over its actions, of its segment's wall time divided by the segment's loop
iterations: the time to plan and execute one action *for all lanes at once*.
``trial_seconds`` is the wall time of the segments it lived through.

Modules:

* `programs` - the trial mesh, the sharded programs and the compile cache of a cell
* `trials`   - the scenes of a task, friction noise, `run_batch` (one batch, no files)
* `lanes`    - `run`: the lane scheduler over every cell, `select`
* `results`  - the trial lines on disk (JSONL, torn-line repair) and the run directory
* `inflight` - the in-flight checkpoints of a cell's lanes
* `lock`     - one writer per results folder (`OutDirLock`)
* `adopt`    - the trials of equal cells from other results folders (`adopt`, `cell_key`)
* `progress` - the status line
* `trap`     - the trap study (`with_trap_test`, `trap_study`), `departures` from the paper's runs
* `summary`  - `summarize`, `paper_marks`, summary.md / .csv / .png
"""

from pushsort_jax.evaluate.adopt import adopt, adopted_sources, cell_key
from pushsort_jax.evaluate.inflight import inflight_path
from pushsort_jax.evaluate.lanes import pending_trials, run, select
from pushsort_jax.evaluate.lock import LOCK_NAME, OutDirLock
from pushsort_jax.evaluate.programs import (
    TRIAL_AXIS,
    _program,  # tests read its cache_info()
    batched_episodes,
    batched_init,
    batched_segments,
    trial_mesh,
)
from pushsort_jax.evaluate.results import RESULTS_GLOB, load_results, prepare_out_dir
from pushsort_jax.evaluate.summary import (SUMMARY_COLUMNS, combined_table, paper_marks, plot_summary, summarize,
                                          write_combined, write_summary)
from pushsort_jax.evaluate.trap import TRAP_THRESHOLDS, departures, trap_on_stats, trap_study, with_trap_test
from pushsort_jax.evaluate.trials import batch_stats, friction_scale, method_config, run_batch

__all__ = [
    "adopt",
    "adopted_sources",
    "cell_key",
    "departures",
    "LOCK_NAME",
    "OutDirLock",
    "RESULTS_GLOB",
    "SUMMARY_COLUMNS",
    "TRAP_THRESHOLDS",
    "TRIAL_AXIS",
    "batch_stats",
    "combined_table",
    "batched_episodes",
    "batched_init",
    "batched_segments",
    "friction_scale",
    "inflight_path",
    "load_results",
    "method_config",
    "paper_marks",
    "pending_trials",
    "plot_summary",
    "prepare_out_dir",
    "run",
    "run_batch",
    "select",
    "summarize",
    "trap_on_stats",
    "trap_study",
    "trial_mesh",
    "with_trap_test",
    "write_combined",
    "write_summary",
]
