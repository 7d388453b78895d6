"""Smoke benchmark: two tiny built-in scenes, two methods, one seed; checks the outputs' schema.

The numbers are meaningless (profile ``smoke``: 1500 points, 30 modes, T = 24, 5 iterations, a
small SDF); the real benchmark comes from running ``tsvec bench``.
"""

import csv
import json

import numpy as np
import pytest

from app import bench, defaults


@pytest.fixture(scope="module")
def smoke_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    rc = bench.bench_main(
        [
            "--profile",
            "smoke",
            # The built-in torus, not the benchmark scene of the same name (that one needs the
            # benchmark data); a comma list and a space list.
            "--scenes",
            "builtin:torus,pot",
            "--methods",
            "gn",
            "tsvec",
            "--seeds",
            "1",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    return out


def test_csv_one_row_per_run(smoke_out):
    with open(smoke_out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["scene"], r["method"], r["seed"]) for r in rows] == [
        ("torus", "gn", "0"),
        ("torus", "tsvec", "0"),
        ("pot", "gn", "0"),
        ("pot", "tsvec", "0"),
    ]
    assert set(bench.CSV_FIELDS) == set(rows[0])
    for r in rows:
        terms = [float(r[t]) for t in ("V_s", "V_a", "V_f", "V_e")]
        assert all(np.isfinite(terms)) and min(terms) >= 0.0
        # V is the sum of its terms (float32 energies: relative tolerance 1e-4).
        assert float(r["V"]) == pytest.approx(sum(terms), rel=1e-4)
        assert 0.0 <= float(r["roi_covered_fraction"]) <= 1.0
        assert int(r["iterations"]) >= 1 and float(r["time_s"]) > 0.0
        assert int(r["steps"]) == 24 and int(r["n_eig"]) == 30
        assert r["sdf_eval"] == defaults.SDF_EVAL
    assert [r["deterministic"] for r in rows] == ["True", "False", "True", "False"]
    assert {r["n_particles"] for r in rows if r["method"] == "tsvec"} == {"3"}


def test_tables_trajectories_and_plots(smoke_out):
    md = (smoke_out / "table.md").read_text()
    for word in ("V_s", "V_a", "V_f", "V_e", "Iter.", "Time (s)", "TSVEC", "GN", "ROI covered"):
        assert word in md
    # Table I rows: scene label, method, 4 terms, V, iter, time, runs, paper V, paper iter.
    # ("| Torus | TSVEC |": the ordering table's row can start "| Torus | TSVEC < GN".)
    rows = [ln for ln in md.splitlines() if ln.startswith("| Torus | TSVEC |")]
    assert len(rows) == 2 and len(rows[0].strip("|").split("|")) == 12
    for scene in ("torus", "pot"):
        for method in ("gn", "tsvec"):
            doc = json.loads(
                (smoke_out / "trajectories" / f"{scene}__{method}__s0.json").read_text()
            )
            poses = np.asarray(doc["poses"], float)
            assert poses.shape == (24, 7) and np.all(np.isfinite(poses))
            assert doc["method"] == method
        for kind in ("convergence", "trajectories"):
            png = smoke_out / "plots" / f"bench_{scene}_{kind}.png"
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((smoke_out / "summary.json").read_text())
    assert summary["n_runs"] == 4 and summary["profile"]["name"] == "smoke"


def test_resume_skips_finished_runs(smoke_out, capsys):
    before = (smoke_out / "runs" / "torus__gn__s0.json").stat().st_mtime_ns
    rc = bench.bench_main(
        [
            "--profile",
            "smoke",
            "--scenes",
            "builtin:torus",
            "--methods",
            "gn",
            "--out",
            str(smoke_out),
            "--resume",
        ]
    )
    assert rc == 0
    assert (smoke_out / "runs" / "torus__gn__s0.json").stat().st_mtime_ns == before
    assert "already in" in capsys.readouterr().err


def test_resume_reruns_runs_of_the_other_sdf_evaluation(smoke_out, tmp_path, capsys):
    import shutil

    out = tmp_path / "out"
    shutil.copytree(smoke_out, out)
    other = next(e for e in ("grid", "network") if e != defaults.SDF_EVAL)
    argv = ["--profile", "smoke", "--scenes", "builtin:torus", "--methods", "gn",
            "--out", str(out), "--resume", "--sdf-eval", other]  # fmt: skip
    assert bench.bench_main(argv) == 0
    assert "already in" not in capsys.readouterr().err  # not mixed with the finished run
    rec = json.loads((out / "runs" / "torus__gn__s0.json").read_text())
    assert rec["sdf_eval"] == other and rec["status"] != "failed"
    assert bench.bench_main(argv) == 0  # now it is there
    assert "already in" in capsys.readouterr().err


def test_progress_eta_leaves_compilation_out():
    import io

    todo = [("pot", "gn", 0), ("pot", "gn", 1), ("pot", "gn", 2)]
    out = io.StringIO()
    p = bench.Progress(todo, {"gn": 100.0}, out)
    p.start(todo[0])
    p.finish(30.0, 1.0, "converged", compile_s=28.0)  # 28 s of the first run was the JIT
    assert p.eta() == pytest.approx(2 * 2.0)  # two runs left at the 2 s measured without it
    assert "28.0 s of it compiling" in out.getvalue()


def test_list_options_take_commas_and_spaces():
    args = bench.build_parser().parse_args(
        ["--methods", "gn,batch-gn", "tsvec", "--scenes", "builtin:torus", "pot,bench:bunny"]
    )
    assert bench.split_list(args.methods) == ["gn", "batch-gn", "tsvec"]
    assert bench.split_list(args.scenes) == ["builtin:torus", "pot", "bench:bunny"]
    assert bench.split_list(["gn,", " ,lbfgs"]) == ["gn", "lbfgs"]


def test_scenes_sharing_a_name_are_refused(tmp_path, capsys):
    argv = ["--profile", "smoke", "--scenes", "builtin:torus,bench:torus", "--out", str(tmp_path)]
    assert bench.bench_main(argv) == 2
    err = capsys.readouterr().err
    assert "share the name torus" in err and not (tmp_path / "runs").exists()


def test_bad_method_in_a_comma_list_is_rejected(tmp_path, capsys):
    assert bench.bench_main(["--methods", "gn,nope", "--out", str(tmp_path)]) == 2
    assert "unknown method(s) ['nope']" in capsys.readouterr().err


def test_bad_method_is_rejected(tmp_path, capsys):
    assert bench.bench_main(["--methods", "nope", "--out", str(tmp_path)]) == 2
    assert "unknown method" in capsys.readouterr().err


def test_aggregate_mean_and_spread():
    recs = [
        dict(
            scene="bunny",
            method="tsvec",
            seed=s,
            failed=False,
            status="max_iters",
            V=v,
            **{t: v / 4 for t in ("V_s", "V_a", "V_f", "V_e")},
            **{c: 0.5 for c in bench.COVERAGE},
            iterations=10,
            time_s=1.0,
        )
        for s, v in enumerate((1.0, 3.0))
    ]
    a = bench.aggregate(recs)[("bunny", "tsvec")]
    assert a["V"]["mean"] == pytest.approx(2.0) and a["V"]["std"] == pytest.approx(1.0)
    assert a["n"] == 2 and a["n_failed"] == 0
