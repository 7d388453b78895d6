"""``tsvec bench``: the paper's benchmark (Table I) on this machine, with tables, plots and files.

Usage::

    tsvec bench [--profile quick|paper|smoke] [--scenes S ...] [--methods M ...] [--seeds N]
                [--data-dir DIR] [--out DIR] [--resume] [--steps T] [--particles N]

Every (scene, method, seed) run plans with :func:`tsvec_core.plan` from the straight-line
initialisation between the two farthest ROI points; all methods share the seeds. Seeds only enter
through the initial noise of the particle methods: ``gn``, ``lbfgs`` and ``ipopt`` start from the
noise-free line (as in the paper) and are deterministic, so they run once per scene and their one
row stands for every seed (CSV column ``deterministic``).

Profiles (every choice is documented in docs/benchmark.md):

* ``paper``: the paper's settings — T = 200, weights 5/3/3/0.1, 300 eigenpairs, K = 60,
  100 particles, TSVEC 1000 iterations step 0.1, SE 9999 iterations step 0.02, kernel length 0.05
  (torus 0.1), 10 seeds, GN/Batch GN stopping at a relative decrease of 1e-4, IPOPT 1000
  iterations / 600 s.
* ``quick``: what fits ≤ 20 minutes for six scenes × six methods on a 2-core CPU (see
  :data:`PROFILES`): same problem (T = 200, all weights, 300 modes, K = 60), fewer particles,
  iterations and seeds, IPOPT with a time cap.
* ``smoke``: tiny problems for the test suite (schema only, numbers meaningless).

Outputs in ``--out`` (default ``bench_out/<profile>``):

* ``runs/<scene>__<method>__s<seed>.json``: one record per run (settings, energies, metrics,
  timings, status) and ``histories/…npz`` (V per iteration and wall time, best and all particles);
* ``trajectories/<scene>__<method>__s<seed>.json``: the best trajectory (tsvec trajectory file);
* ``results.csv``: one row per run; ``table.md``: Table I layout (mean over seeds ± std) with the
  coverage figures and the paper's values; ``summary.json``: machine, load, profile;
* ``plots/bench_<scene>_convergence.png`` (V vs iteration and vs wall time) and
  ``plots/bench_<scene>_trajectories.png`` (best trajectory of each method on the cloud).

``--resume`` keeps finished runs found in ``--out`` and only runs the missing ones, so a profile
can be run in pieces (e.g. one scene at a time); the tables are always rebuilt from all records.

The package: :mod:`._entries` (the benchmark's entries, scenes and the paper's table),
:mod:`._profiles` (profiles, each run's PlanConfig), :mod:`._runs` (one run: preparation, plan,
record, files), :mod:`._progress` (the status line), :mod:`._report` (tables, summary, plots
via :mod:`app.bench_plots`), :mod:`._main` (the CLI and the run loop); Ray: :mod:`app.bench_ray`.
"""

from ._entries import BENCH_SCENES as BENCH_SCENES
from ._entries import ENTRIES as ENTRIES
from ._entries import ENTRY as ENTRY
from ._entries import METHOD_COLOR as METHOD_COLOR
from ._entries import METHOD_LABEL as METHOD_LABEL
from ._entries import METHOD_ORDER as METHOD_ORDER
from ._entries import PAPER_TABLE as PAPER_TABLE
from ._entries import SCENE_LABEL as SCENE_LABEL
from ._entries import SINGLE as SINGLE
from ._entries import BenchEntry as BenchEntry
from ._entries import core_method as core_method
from ._main import bench_main as bench_main
from ._main import bench_overrides as bench_overrides
from ._main import build_parser as build_parser
from ._main import configure_jax as configure_jax
from ._main import run_bench as run_bench
from ._main import split_list as split_list
from ._profiles import PROFILES as PROFILES
from ._profiles import Profile as Profile
from ._profiles import run_config as run_config
from ._progress import Progress as Progress
from ._progress import RayProgress as RayProgress
from ._progress import format_seconds as format_seconds
from ._report import aggregate as aggregate
from ._report import coverage_markdown as coverage_markdown
from ._report import ordering_markdown as ordering_markdown
from ._report import paper_table_markdown as paper_table_markdown
from ._report import table_markdown as table_markdown
from ._report import write_csv as write_csv
from ._report import write_outputs as write_outputs
from ._runs import COVERAGE as COVERAGE
from ._runs import CSV_FIELDS as CSV_FIELDS
from ._runs import TERMS as TERMS
from ._runs import PreparedScene as PreparedScene
from ._runs import RunOutput as RunOutput
from ._runs import cloud_arrays as cloud_arrays
from ._runs import execute_run as execute_run
from ._runs import load_records as load_records
from ._runs import prepare_bench_scene as prepare_bench_scene
from ._runs import run_key as run_key
from ._runs import save_cloud as save_cloud
from ._runs import write_run as write_run
