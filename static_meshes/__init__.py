"""Built-in meshes shipped with tsvec (generated, CC0; see README.md and index.json here).

A package only so that the meshes install with the wheel: ``MESH_DIR`` is their folder, also in
a non-editable install. ``$TSVEC_STATIC_MESHES`` points the app at another folder.
"""

import os
from pathlib import Path

MESH_DIR = Path(os.environ.get("TSVEC_STATIC_MESHES") or Path(__file__).resolve().parent)
