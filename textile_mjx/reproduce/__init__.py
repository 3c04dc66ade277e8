"""The whole paper in one command: train, evaluate, compare and report the twelve experiments.

:func:`reproduce` trains each experiment once with all its seeds vmapped
(:func:`textile_mjx.train.run`, the device's profile under the caller's ``--set``;
:mod:`textile_mjx.profiles`), evaluates every seed on the held-out spools with the native
replay (:func:`textile_mjx.evaluate.evaluate_run`), plans the same spools with the baselines
(:func:`textile_mjx.baselines.compare.compare`, the policies timed beside them) and builds the
report (:func:`textile_mjx.report.build_report`) into ``OUT``: ``OUT/index.md`` and the rest of
the report, ``OUT/runs/<experiment>/reproduce/`` the runs, ``OUT/runs/baselines.json`` (and
``layout_baselines.json`` for experiments on drawn layouts: :func:`.steps.query_sets`).

Resume: what is done is read off the files, with no state file of its own, because every step
already ends by writing its result atomically or as its last act, and a separate record could
only disagree with them. A run is trained when its ``policy/`` exists and its ``metrics.jsonl``
reached the budget (``run.total_steps``); a run with a checkpoint resumes from it
(``train.run(resume=True)``); a run folder without one starts again. A run's ``experiment.json``
must be the planned experiment (another ``--seeds`` or ``--set`` into the same ``OUT`` is an
error, not a silent mix). An evaluation is done when ``eval.json`` holds the asked number of
episodes (native-checked when asked), the baselines when their file holds every planner on
as many queries and times every policy of its set; the report is rebuilt every time (it reads
only those files).

Processes: on an accelerator the experiments train side by side, each in a process of its own
that also evaluates it and times its policy for the baselines' table (``jobs``;
:func:`default_jobs`), sharing the card and the compile cache, and the baselines' planners run
in one more process meanwhile, trajectory optimisation (compiled at the start) once every
experiment has ended, so that its batch has the card to itself (their time per query is then
measured on a shared machine, which ``baselines.json`` says under ``beside``;
:mod:`.side_by_side`, where NVIDIA's Multi-Process Service lets their kernels run at once); on
a CPU everything runs one after the other in one process, which drops its compiled programs
after each experiment (:func:`.run._drop_compiled`). The native replays and the RRT-Connect
queries outside the training processes use a pool of worker processes on a machine with more
than two cores (:mod:`textile_mjx.evaluate.workers`; the numbers are those of the serial code).

The modules: :mod:`.plan` (the config, the plan, the runs' state read off their files),
:mod:`.steps` (one experiment, the baselines), :mod:`.side_by_side` (the processes) and
:mod:`.run` (:func:`reproduce`).
"""

from textile_mjx.reproduce.plan import (
                                        ALL_JOBS,
                                        RUN_ID,
                                        SHARED_CARD,
                                        ReproduceConfig,
                                        Reproduced,
                                        ReproduceError,
                                        default_jobs,
                                        plan,
                                        run_state,
)
from textile_mjx.reproduce.run import reproduce
from textile_mjx.reproduce.side_by_side import mps_running

__all__ = ["ALL_JOBS", "RUN_ID", "ReproduceConfig", "ReproduceError", "Reproduced",
           "SHARED_CARD", "default_jobs", "mps_running", "plan", "reproduce", "run_state"]
