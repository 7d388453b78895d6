"""tsvec_core: ergodic surface-coverage trajectory optimisation on SE(3).

Pure library (numpy, jax, jaxlie, scipy, trimesh, robust-laplacian, optax): scene preparation,
the SE(3) trajectory energy and its structured Jacobian, six optimisers behind one
:func:`plan`, metrics and trajectory files. The private ``_module.py`` files hold one concept
each; this module re-exports the public API.
"""

from ._compiled import executable_cache as executable_cache
from ._compiled import set_executable_cache as set_executable_cache
from ._devices import ENV_CPU_DEVICES as ENV_CPU_DEVICES
from ._devices import use_cpu_devices as use_cpu_devices
from ._energy import Linearization as Linearization
from ._energy import Residuals as Residuals
from ._energy import energy as energy
from ._energy import energy_terms as energy_terms
from ._energy import gradient as gradient
from ._energy import linearize as linearize
from ._errors import TsvecInputError as TsvecInputError
from ._io import ColoredCloud as ColoredCloud
from ._io import check_declared_counts as check_declared_counts
from ._io import load_any as load_any
from ._io import load_colored_ply as load_colored_ply
from ._io import load_mesh as load_mesh
from ._io import precheck_upload as precheck_upload
from ._io import save_colored_ply as save_colored_ply
from ._lie import so3_matrix_from_wxyz as so3_matrix_from_wxyz
from ._lie import so3_wxyz_from_matrix as so3_wxyz_from_matrix
from ._metrics import trajectory_metrics as trajectory_metrics
from ._native import ENV_NATIVE as ENV_NATIVE
from ._native import NativeStatus as NativeStatus
from ._native import native_status as native_status
from ._native import set_native_cache as set_native_cache
from ._optimizers._registry import METHODS as METHODS
from ._optimizers._registry import Method as Method
from ._optimizers._registry import method_spec as method_spec
from ._plan import PLAN_BOUNDS as PLAN_BOUNDS
from ._plan import VARIANTS as VARIANTS
from ._plan import PlanConfig as PlanConfig
from ._plan import PlanResult as PlanResult
from ._plan import Snapshot as Snapshot
from ._plan import plan as plan
from ._problem import SDF_EVALS as SDF_EVALS
from ._problem import Problem as Problem
from ._problem import Weights as Weights
from ._problem import farthest_roi_pair as farthest_roi_pair
from ._problem import initial_trajectories as initial_trajectories
from ._problem import make_problem as make_problem
from ._problem import problem_from_arrays as problem_from_arrays
from ._scene import BENCHMARK_SCENES as BENCHMARK_SCENES
from ._scene import Scene as Scene
from ._scene import SceneConfig as SceneConfig
from ._scene import load_benchmark_scene as load_benchmark_scene
from ._scene import prepare_scene as prepare_scene
from ._scene import scene_from_colored_ply as scene_from_colored_ply
from ._scene import scene_from_mesh as scene_from_mesh
from ._sdf import SdfConfig as SdfConfig
from ._sdf import SdfModel as SdfModel
from ._sdf import SdfReport as SdfReport
from ._sdf import load_sdf as load_sdf
from ._sdf import save_sdf as save_sdf
from ._sdf import train_sdf as train_sdf
from ._trajectory_io import TrajectoryFile as TrajectoryFile
from ._trajectory_io import load_trajectory as load_trajectory
from ._trajectory_io import make_trajectory as make_trajectory
from ._trajectory_io import save_trajectory as save_trajectory
from ._trajectory_io import to_jsonable as to_jsonable
from ._trajectory_io import trajectory_bytes as trajectory_bytes
from ._trajectory_io import utc_now as utc_now
