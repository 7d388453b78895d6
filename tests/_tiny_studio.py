"""A real Studio on a tiny built-in ball scene (400 points, 12 modes), for server-side tests."""

import json

import trimesh


def make_tiny_studio(tmp_path_factory, **options):
    """Start a Studio on loopback (port 0) with a ball mesh; ``options`` go to StudioOptions."""
    from app.studio.server import Studio, StudioOptions
    from tsvec_core._scene import SceneConfig
    from tsvec_core._sdf import SdfConfig

    meshes = tmp_path_factory.mktemp("meshes")
    trimesh.creation.icosphere(subdivisions=2, radius=0.5).export(meshes / "ball.obj")
    (meshes / "index.json").write_text(json.dumps([{"name": "ball", "file": "ball.obj"}]))
    studio = Studio(
        StudioOptions(
            data_dir=tmp_path_factory.mktemp("data"),
            port=0,
            mesh_dir=meshes,
            scene_config=SceneConfig(n_points=400, n_eig=12),
            sdf_config=SdfConfig(steps=30),
            initial_scene="ball",
            warmup=False,
            **options,
        )
    )
    assert studio.wait_scene_ready(180)
    return studio
