"""Scene names (app.scenes), the shared defaults (app.defaults) and the CLI's help and lists.

Every test here builds its own benchmark folder (a copy of a built-in mesh's points as a coloured
PLY) or hides the data, so it runs the same with or without ``../shared``.
"""

from __future__ import annotations

import io
import time
from pathlib import Path

import numpy as np
import pytest

from app import defaults, scenes
from app.cli import _PlanProgress, main, plan_parser
from tsvec_core import BENCHMARK_SCENES, TsvecInputError, save_colored_ply


def _fake_benchmark(root: Path, name: str = "torus") -> Path:
    """``root/<name>/<name>_colored.ply``: 300 points with an ROI, the benchmark layout."""
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(300, 3))
    ply = root / BENCHMARK_SCENES[name][0]
    ply.parent.mkdir(parents=True, exist_ok=True)
    save_colored_ply(ply, pts, None, (pts[:, 0] > 0).astype(float))
    return ply


@pytest.fixture
def no_data(monkeypatch, tmp_path):
    """The benchmark data hidden: TSVEC_DATA_DIR and TSVEC_MESH_DIR at an empty folder."""
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.setenv("TSVEC_DATA_DIR", str(empty))
    monkeypatch.setenv("TSVEC_MESH_DIR", str(empty))
    return empty


@pytest.fixture
def fake_data(monkeypatch, tmp_path):
    root = tmp_path / "bench_scenes"
    _fake_benchmark(root, "torus")
    _fake_benchmark(root, "bunny")
    monkeypatch.setenv("TSVEC_DATA_DIR", str(root))
    monkeypatch.delenv("TSVEC_MESH_DIR", raising=False)
    return root


# ---------------------------------------------------------------- name resolution


def test_prefixes_pick_the_kind(fake_data):
    b = scenes.find_scene("builtin:torus")
    assert b.kind == "builtin" and b.path.name == "torus.obj" and b.spec == "builtin:torus"
    for spec in ("bench:torus", "benchmark:torus", "BENCH:torus"):
        c = scenes.find_scene(spec)
        assert c.kind == "bench" and c.path == fake_data / "torus" / "torus_colored.ply"
    assert scenes.find_scene("builtin:pot").kind == "builtin"


def test_bare_shared_name_prefers_the_benchmark_and_says_so(fake_data):
    c = scenes.find_scene("torus")
    assert c.kind == "bench"
    assert "benchmark scene" in c.note and "builtin:torus" in c.note  # how to get the other


def test_bare_shared_name_without_data_is_the_builtin_and_says_why(no_data):
    c = scenes.find_scene("torus")
    assert c.kind == "builtin" and c.path.name == "torus.obj"
    assert "built-in mesh" in c.note and str(no_data / "torus" / "torus_colored.ply") in c.note


def test_bare_unshared_names(fake_data):
    assert scenes.find_scene("pot").kind == "builtin"
    assert scenes.find_scene("bunny").kind == "bench"


def test_errors_list_every_place_looked(no_data):
    with pytest.raises(TsvecInputError) as e:
        scenes.find_scene("bunny")
    msg = str(e.value)
    assert "\n" not in msg
    assert str(Path("bunny").resolve()) in msg  # the file it looked for
    assert str(scenes.STATIC_MESHES) in msg and "pot" in msg  # the built-in meshes
    assert str(no_data / "bunny" / "bunny_colored.ply") in msg and "$TSVEC_DATA_DIR" in msg
    assert "tsvec data fetch" in msg
    with pytest.raises(TsvecInputError, match=r"bench.*torus.*not found.*TSVEC_DATA_DIR"):
        scenes.find_scene("bench:torus")
    with pytest.raises(TsvecInputError, match="unknown built-in mesh 'bunny'.*pot"):
        scenes.find_scene("builtin:bunny")
    with pytest.raises(TsvecInputError, match="unknown benchmark scene 'teapot'.*mustardbottle"):
        scenes.find_scene("bench:teapot")
    with pytest.raises(TsvecInputError, match="nope.ply: no such file"):
        scenes.find_scene("nope.ply")


def test_no_default_data_outside_a_checkout(monkeypatch, tmp_path):
    # An installed package (no checkout around it) never looks in site-packages/../shared.
    monkeypatch.delenv("TSVEC_DATA_DIR", raising=False)
    monkeypatch.setenv("TSVEC_STUDIO_DATA_DIR", str(tmp_path / "studio"))
    monkeypatch.setattr(scenes, "_checkout_root", lambda: None)
    assert scenes.benchmark_data_dir() == tmp_path / "studio" / "benchmark_scenes"
    with pytest.raises(TsvecInputError) as e:
        scenes.find_scene("bench:torus")
    assert "shared" not in str(e.value) and "site-packages" not in str(e.value)


def test_data_dir_argument_and_fetch_layout(tmp_path, no_data):
    root = tmp_path / "fetched"
    _fake_benchmark(root / "benchmark_scenes", "spot")
    (root / "meshes").mkdir()
    c = scenes.find_scene("spot", data_dir=root)  # --data-dir beats $TSVEC_DATA_DIR
    assert c.kind == "bench" and c.mesh_dir == root / "meshes"
    assert scenes.benchmark_data_dir(root) == root / "benchmark_scenes"


def test_defaults_in_order_each_scene_from_the_first_that_has_it(monkeypatch, tmp_path):
    # A partial `tsvec data fetch` (spot only) in the studio data folder does not hide the
    # torus that ../shared beside the checkout has; meshes come from beside the scene's folder.
    monkeypatch.delenv("TSVEC_DATA_DIR", raising=False)
    monkeypatch.delenv("TSVEC_MESH_DIR", raising=False)
    monkeypatch.setenv("TSVEC_STUDIO_DATA_DIR", str(tmp_path / "studio"))
    _fake_benchmark(tmp_path / "studio" / "benchmark_scenes", "spot")
    _fake_benchmark(tmp_path / "shared" / "benchmark_scenes", "torus")
    (tmp_path / "shared" / "meshes").mkdir()
    monkeypatch.setattr(scenes, "_checkout_root", lambda: tmp_path / "repo")
    spot, torus = scenes.find_scene("spot"), scenes.find_scene("bench:torus")
    assert spot.path.is_relative_to(tmp_path / "studio") and spot.mesh_dir is None
    assert torus.path.is_relative_to(tmp_path / "shared")
    assert torus.mesh_dir == tmp_path / "shared" / "meshes"
    with pytest.raises(TsvecInputError) as e:
        scenes.find_scene("bench:hand")
    assert str(tmp_path / "studio") in str(e.value) and str(tmp_path / "shared") in str(e.value)


def test_builtin_index_read_leniently(monkeypatch, tmp_path):
    # $TSVEC_STATIC_MESHES may point at a folder whose index.json is a bare list (the studio's
    # catalog accepts it too) or broken; listing benchmark scenes must not crash on it.
    (tmp_path / "ball.obj").write_text("v 0 0 0\n")
    monkeypatch.setattr(scenes, "STATIC_MESHES", tmp_path)
    (tmp_path / "index.json").write_text('[{"name": "ball", "file": "ball.obj"}, {"name": "x"}]')
    assert list(scenes.builtin_meshes()) == ["ball"]
    assert scenes.find_scene("builtin:ball").path == tmp_path / "ball.obj"
    (tmp_path / "index.json").write_text("{not json")
    assert scenes.builtin_meshes() == {}


def test_scene_label_is_file_name_safe():
    assert scenes.scene_label("builtin:torus") == "torus"
    assert scenes.scene_label("bench:torus") == "torus"
    assert scenes.scene_label("torus") == "torus"
    assert scenes.scene_label("/x/y/bunny_colored.ply") == "bunny"
    assert scenes.scene_label("parts/widget.obj") == "widget"


def test_resolve_scene_reports_the_choice(fake_data, tmp_path):
    said: list[str] = []
    cfg = scenes.SceneConfig(n_eig=8, knn_k=8, laplacian_neighbors=10)
    scene = scenes.resolve_scene("bench:torus", config=cfg, cache_dir=tmp_path, say=said.append)
    assert scene.n_points == 300 and scene.name == "torus"
    assert len(said) == 1 and "benchmark scene" in said[0]


def test_core_has_no_default_data_location(monkeypatch):
    import tsvec_core

    assert not hasattr(tsvec_core, "benchmark_data_dir")
    assert not hasattr(tsvec_core, "mesh_data_dir")
    monkeypatch.delenv("TSVEC_DATA_DIR", raising=False)
    with pytest.raises(TsvecInputError, match="no benchmark data folder"):
        tsvec_core.load_benchmark_scene("torus")


def test_plan_cli_scene_errors_are_one_line(no_data, capsys):
    assert main(["plan", "--scene", "bench:bunny", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(no_data / "bunny" / "bunny_colored.ply") in err
    assert main(["plan", "--scene", "builtin:teapot", "--quiet"]) == 2
    assert "unknown built-in mesh 'teapot'" in capsys.readouterr().err


# ---------------------------------------------------------------- shared defaults and --help


def test_cli_defaults_are_the_shared_ones(monkeypatch, tmp_path):
    args = plan_parser().parse_args(["--scene", "pot"])
    assert args.preset == defaults.PRESET and args.method == defaults.METHOD
    assert args.steps is None  # -> defaults.steps(args.preset): the studio's T (test below)
    assert defaults.steps(args.preset) == defaults.STEPS["fast"] == 100
    assert defaults.steps("paper") == 200
    monkeypatch.setenv("TSVEC_CACHE_DIR", str(tmp_path / "c"))
    monkeypatch.delenv("TSVEC_JAX_CACHE", raising=False)
    assert defaults.cache_dir() == tmp_path / "c"
    assert defaults.jax_cache_dir() == tmp_path / "c" / "jax"
    assert defaults.jax_cache_dir(tmp_path / "d") == tmp_path / "d" / "jax"


def test_bench_profiles_use_the_shared_horizons():
    from app import bench

    assert bench.PROFILES["paper"].steps == defaults.steps("paper")
    assert bench.PROFILES["quick"].steps == defaults.steps("fast")
    assert all(s.startswith("builtin:") for s in bench.PROFILES["smoke"].scenes)


def test_studio_plan_tab_and_caches_match_the_cli(tmp_path_factory, monkeypatch):
    from _tiny_studio import make_tiny_studio

    cache = tmp_path_factory.mktemp("cache")
    monkeypatch.setenv("TSVEC_CACHE_DIR", str(cache))
    studio = make_tiny_studio(tmp_path_factory)
    try:
        args = plan_parser().parse_args(["--scene", "pot"])
        cfg = defaults.plan_config(args.method, args.preset)
        assert studio.ui.steps.value == defaults.steps(args.preset)
        assert studio.ui.method_dd.value == args.method
        assert studio.ui.n_particles.value == cfg.n_particles
        assert studio.ui.iters.value == cfg.iters
        assert studio.cache_dir == cache.resolve()  # where `tsvec plan --cache-dir` defaults to
        # The CLI's path (app.scenes, default cache folder) finds what the studio prepared: the
        # same mesh and settings hit the basis cache and the SDF cache, nothing is prepared again.
        ball = next(s for s in studio.scenes.sources if s.name == "ball")
        scene = scenes.resolve_scene(str(ball.path), config=studio.scene_config)
        assert scene.cache_hit
        _, report = scenes.scene_sdf(scene, studio.sdf_config)
        assert report.cached
    finally:
        studio.close()


@pytest.mark.parametrize(
    "argv",
    [["plan", "--help"], ["bench", "--help"], ["serve", "--help"], ["data", "fetch", "--help"]],
)
def test_help_prints_real_defaults(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "None" not in out


def test_plan_help_shows_each_default_once(capsys):
    with pytest.raises(SystemExit):
        main(["plan", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "w_s,w_a,w_f,w_e (default: 5,3,3,0.1) --out" in out  # once, not twice
    assert "(default: fast)" in out and "(default: tsvec)" in out and "(default: 0)" in out
    assert f"(default: {defaults.cache_dir()})" in out
    assert "steps T: 100 / 200" in out  # the preset table


def test_data_fetch_scene_list_takes_commas_and_prefixes(capsys):
    from app import data_fetch

    assert data_fetch.fetch_main(["--list", "--scene", "spot,bench:torus", "--scene", "hand"]) == 0
    listed = [line.split("\t")[0] for line in capsys.readouterr().out.splitlines()]
    want = {"spot", "torus", "hand"}
    assert sorted(listed) == sorted(f.path for f in data_fetch.FILES if f.scene in want)
    assert data_fetch.fetch_main(["--list", "--scene", "spot,teapot"]) == 2
    assert "unknown --scene teapot" in capsys.readouterr().err


# ---------------------------------------------------------------- progress


class _Snap:
    def __init__(self, i: int):
        self.iteration, self.best = i, 0
        self.V = self.best_V = np.array([1.0 / i])  # the core's Snapshot: current and best V


def test_progress_eta_starts_after_compilation():
    out = io.StringIO()
    p = _PlanProgress("tsvec", 200, stream=out)
    assert "compiling" in out.getvalue() and p.bar is None
    time.sleep(0.2)  # the first chunk: compilation
    before = time.time()
    p(_Snap(1))
    # The bar (and so its rate and ETA) starts when the first chunk has returned.
    assert p.bar is not None and p.bar.start_t >= before and p.bar.n == p.bar.initial == 1
    p(_Snap(40))
    assert p.bar.n == 40
    p.close()
    assert "compiled and ran the first chunk in 0." in out.getvalue()
