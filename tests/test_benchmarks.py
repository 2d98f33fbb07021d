"""Smoke runs of the cost, precision and MHD-suite benchmark scripts at the smallest sizes their
scenes allow: they run through, print their table and write JSON whose figures are
consistent (the figures themselves are measured, never asserted)."""
import json

import pytest

from benchmarks import cost, mhd_suite, ordering, precision, tradeoff


@pytest.fixture
def results(tmp_path, monkeypatch):
    monkeypatch.setenv("SPMHD_BENCH_RESULTS", str(tmp_path))
    return tmp_path


def test_precision_benchmark_table_and_json(results, capsys):
    assert precision.main(["--size", "16", "--steps", "1", "--repeats", "2"]) == 0
    table = capsys.readouterr().out
    assert "float64/float32" in table and "no build" in table
    res = json.loads((results / "precision.json").read_text())
    assert res["n"] == 16 and res["particles"] > 0 and res["repeats"] == 2
    rows, ratio = res["ns_per_particle_step"], res["ratio_float64_over_float32"]
    for dtype in ("float64", "float32"):
        row = rows[dtype]
        for part in ("step", "build", "density", "rates"):
            assert 0 < row[part]["min"] <= row[part]["median"]
        # the step less its build, round by round, is below the step of each round
        assert row["no_build"]["min"] <= row["step"]["min"]
        assert 0.0 <= res["rebuilds_per_step"][dtype] <= 1.0
    assert set(ratio) == {"step", "build", "density", "rates", "no_build", "rest"}
    assert ratio["step"]["min"] == pytest.approx(rows["float64"]["step"]["min"] / rows["float32"]["step"]["min"])


def test_cost_benchmark_row(results, capsys):
    assert cost.main(["--sizes", "16", "--layers", "8", "--physics", "mhd", "--steps", "2", "--repeats", "1"]) == 0
    assert "wall ns/p/st" in capsys.readouterr().out
    (row,) = json.loads((results / "cost.json").read_text())["rows"]
    assert row["physics"] == "mhd" and row["dtype"] == "float64" and row["n"] == 16
    assert row["wall_ns_per_particle_step"] > 0 and row["cpu_ns_per_particle_step"] > 0
    assert row["capacity"] >= row["mean_neighbours"] >= row["mean_prefix"] > 0
    assert row["compile_cold_s"] > 0 and row["compile_cached_s"] is None
    assert row["peak_rss_kb_per_particle"] > 0


def test_mhd_suite_benchmark_rows(results, capsys):
    assert mhd_suite.main(["--presets", "rj-4d", "--nx", "16", "32"]) == 0
    assert "rj-4d" in capsys.readouterr().out
    rows = json.loads((results / "mhd_suite.json").read_text())["rows"]
    assert [r["nx"] for r in rows] == [16, 32] and {r["reference"] for r in rows} == {"rj_4d_t0.16.npz"}
    assert set(rows[0]["L1"]) == {"rho", "vx", "vy", "By", "vz", "Bz"} and all(v > 0 for v in rows[0]["L1"].values())
    assert "order" not in rows[0] and set(rows[1]["order"]) == set(rows[1]["L1"])
    # one preset per shipped reference: rj-5a is the brio-wu-gamma2 problem
    assert mhd_suite.suite_presets() == ["brio-wu", "brio-wu-gamma2", "rj-1a", "rj-1b", "rj-2a", "rj-2b", "rj-3a",
                                         "rj-4a", "rj-4b", "rj-4c", "rj-4d"]


@pytest.mark.slow
def test_ordering_benchmark_table_and_json(results, tmp_path, capsys):
    """The smallest slab run briefly, then the four orders timed once (slow: 40-60 s of
    compiles)."""
    snap = tmp_path / "mixed.npz"
    assert ordering.main(["--nx", "16", "--nz", "8", "--t-mix", "0.01", "--snapshot", str(snap), "--steps", "1",
                          "--rounds", "1"]) == 0
    assert snap.exists() and "reorder per rebuild" in capsys.readouterr().out
    res = json.loads((results / "ordering.json").read_text())
    assert set(res["step"]) == {"lattice", "shuffled", "curve", "morton"}
    for case in res["step"].values():
        assert 0 < case["fastest"] <= case["median"] and case["cpu_fastest"] > 0
    assert max(res["agreement_with_lattice"].values()) < 1e-10
    locality = res["median_index_distance_of_neighbours"]
    assert locality["curve"] < locality["shuffled"]


def test_tradeoff_pareto_front_and_replot(tmp_path, capsys):
    """pareto_front keeps the runs no faster run matches within 1 % in error (a tie
    within 1 % goes to the faster run); --replot redraws the plot from a results file
    alone, and a file without rows is a usage error naming it."""
    row = lambda kernel, nx, wall, err: dict(problem="alfven", kernel=kernel, nx=nx, dtype="float64", wall_s=wall,
                                            error=err)
    rows = [row("m4", 16, 1.0, 0.1), row("m6", 16, 2.0, 0.1005), row("m4", 32, 3.0, 0.05), row("m6", 32, 2.5, 0.2),
            row("wendland_c4", 32, 4.0, 0.01)]
    front = tradeoff.pareto_front(rows)
    assert [(r["kernel"], r["nx"]) for r in front] == [("m4", 16), ("m4", 32), ("wendland_c4", 32)]
    results = tmp_path / "tradeoff_2d.json"
    results.write_text(json.dumps(dict(meta={}, rows=rows + [dict(r, problem="brio-wu") for r in rows])))
    assert tradeoff.main(["--replot", str(results)]) == 0
    assert (tmp_path / "tradeoff_2d.png").stat().st_size > 20_000
    (tmp_path / "empty.json").write_text("{}")
    with pytest.raises(SystemExit) as stop:
        tradeoff.main(["--replot", str(tmp_path / "empty.json")])
    assert stop.value.code == 2 and "empty.json: not a results file with rows" in capsys.readouterr().err
