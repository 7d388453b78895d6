"""tsvec_core: ergodic surface-coverage trajectory optimisation on SE(3).

Pure library (numpy, jax, jaxlie, scipy, trimesh, robust-laplacian, optax). Public API is
re-exported here; the private ``_module.py`` files hold one concept each.
"""

from ._errors import TsvecInputError as TsvecInputError
