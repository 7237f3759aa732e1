"""Scenario sweeps: controllers x scenarios x parameter perturbations x seeds.

A sweep is described by a TOML spec (the shipped default is
``data/compare_default.toml``; see it for every key). :func:`load_spec` parses and
validates it (a bad key is a one-line :class:`~spinectl.errors.ConfigError` naming
the key), :func:`expand` turns it into independent :class:`Task` objects, each with
a stable key (a hash of everything that defines its result: controller and its
options, scenario, plant and design parameters, sensors, seed and the model code),
and :func:`run_sweep` runs them; :meth:`SweepResult.to_frames` hands over the tables
(runs, metrics per joint, scenarios) that :mod:`spinectl.report` turns into a page.

One concern a module: ``_spec`` (reading and validating the spec), ``_plan`` (tasks
and their keys), ``_worker`` (building a controller, running a task), ``_executors``
(in-process, local processes, Dask), ``_cache`` (results on disk), ``_estimate`` (what
a run will cost before it starts), ``_run`` (the orchestration) and ``_result``
(:class:`SweepResult` and its tables). The scenarios a spec names come from
:data:`spinectl.scenarios.CLOSED_LOOP`.

Execution
---------
* Results are cached on disk, one file per task key, written as each task
  finishes: an interrupted sweep restarts and computes only the missing tasks.
* Before the tasks fan out, every controller is built once (the builds run in
  parallel, one per worker): this designs it (a gain schedule takes seconds) and
  compiles its rolled closed-loop chunk to C (:mod:`spinectl.codegen`, cached by
  source hash). The built controller travels pickled with its tasks, so the
  workers neither design it again nor compile the same code twice: they load the
  shared libraries. The cache holds data only (results as ``.npz``, build
  outcomes as JSON; nothing is unpickled from it, a damaged entry is a miss): a later
  sweep with runs left to do builds their controllers again (compiled code is reused).
* A Python-side controller (NMPC) is timed when it is built: a short closed loop,
  call by call on the CPU clock, whose first calls are left out as warm-up
  (:func:`steady_call_cost`). Its steady CPU time per sample x a run's samples is the
  run's estimate (``estimated_s`` beside ``wall_s`` in the run table): the scheduler
  starts the dearest runs first, and the spec's ``max_estimated_run_s`` /
  ``max_estimated_controller_s`` leave out runs that would take too long ("not run").
* A controller named ``module:Class`` is imported only with ``allow_plugins=True``.
* Default executor: local worker processes (``spawn`` start method, all cores);
  ``workers=1`` runs in this process. With ``scheduler="tcp://HOST:PORT"`` (or a
  ``distributed.Client``) the tasks run on a Dask distributed cluster (the
  ``dask`` extra); a task whose worker is lost is rescheduled by Dask and one
  that raises is retried.
* The plant runs with the (perturbed) parameters of the task; the controller is
  always designed on the nominal parameters, as it would be before touching the
  hardware: the perturbations measure robustness to model error.
"""

from ..fingerprint import code_fingerprint, fingerprint_files, hash_files
from ..io import csv_bytes
from ._cache import ResultCache
from ._executors import DaskExecutor, ProcessExecutor, SerialExecutor, make_executor
from ._plan import ControllerRequest, Plan, Task, expand, request_key, task_key
from ._run import (
    FAILED,
    NOT_RUN,
    RUN_COLS,
    Estimate,
    SweepFailed,
    SweepFrames,
    SweepResult,
    estimate,
    run_sweep,
)
from ._spec import DEFAULT_SPEC, Perturbation, ScenarioEntry, SweepSpec, load_spec, parse_spec
from ._worker import (
    ControllerInfo,
    TaskResult,
    TimeLimitExceeded,
    compute_metrics,
    envelope,
    prepare_controller,
    run_task,
    steady_call_cost,
)

__all__ = ["DEFAULT_SPEC", "FAILED", "NOT_RUN", "RUN_COLS", "ControllerInfo", "ControllerRequest",
           "DaskExecutor", "Estimate", "Perturbation", "Plan", "ProcessExecutor", "ResultCache",
           "ScenarioEntry", "SerialExecutor", "SweepFailed", "SweepFrames", "SweepResult",
           "SweepSpec", "Task", "TaskResult", "TimeLimitExceeded", "code_fingerprint",
           "compute_metrics", "csv_bytes", "envelope", "estimate", "expand", "fingerprint_files",
           "hash_files", "load_spec", "make_executor", "parse_spec", "prepare_controller",
           "request_key", "run_sweep", "run_task", "steady_call_cost", "task_key"]
