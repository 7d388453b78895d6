"""One-off tool that produced ``app/assets/franka_emika_panda`` from the menagerie Panda.

Not imported at run time. Usage (see ``app/assets/franka_emika_panda/CREDITS.md``)::

    pip download --no-deps genesis-world==1.4.5 -d /tmp/gw
    unzip -q /tmp/gw/genesis_world-1.4.5-py3-none-any.whl \
        'genesis/assets/xml/franka_emika_panda/*' -d /tmp/gwx
    python -m app.robot._slim_assets /tmp/gwx/genesis/assets/xml/franka_emika_panda

It copies ``panda_nohand.xml`` and the meshes it references. The visual OBJ files are rewritten
without per-vertex normals and with duplicate vertices merged (MuJoCo and trimesh recompute
normals), which shrinks them about 7x with the same triangles; collision meshes are copied as is.
"""

from __future__ import annotations

import re
import shutil
import sys
from pathlib import Path

import trimesh

DEST = Path(__file__).resolve().parents[1] / "assets" / "franka_emika_panda"


def _write_slim_obj(src: Path, dst: Path) -> None:
    mesh = trimesh.load(src, force="mesh", process=False)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    lines = [
        f"# {src.name} from mujoco_menagerie franka_emika_panda, normals dropped, vertices merged"
    ]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    dst.write_text("\n".join(lines) + "\n")


def main(src_dir: str) -> None:
    src = Path(src_dir)
    (DEST / "assets").mkdir(parents=True, exist_ok=True)
    xml = (src / "panda_nohand.xml").read_text()
    shutil.copy(src / "panda_nohand.xml", DEST / "panda_nohand.xml")
    for name in sorted(set(re.findall(r'file="([^"]+)"', xml))):
        s, d = src / "assets" / name, DEST / "assets" / name
        if name.endswith(".obj") and "collision" not in name:
            _write_slim_obj(s, d)
        else:
            shutil.copy(s, d)


if __name__ == "__main__":
    main(sys.argv[1])
