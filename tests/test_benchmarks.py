"""Smoke runs of the cost, precision and MHD-suite benchmark scripts at the smallest sizes their
scenes allow: they run through, print their table and write JSON whose figures are
consistent (the figures themselves are measured, never asserted)."""
import json

import pytest

from benchmarks import cost, gradients, mhd_suite, ordering, precision, tradeoff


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


@pytest.mark.slow
def test_gradients_benchmark_cost_rows(results, capsys):
    """The cost part at 16², 4 steps: one row per step count with the four timings and
    the reverse pass's memory (slow: three gradient compiles in a subprocess)."""
    gradients.main(["--parts", "cost", "--cost-nx", "16", "--cost-steps", "4", "--rounds", "1"])
    assert "rev/fwd" in capsys.readouterr().out
    (row,) = json.loads((results / "gradients.json").read_text())["rows"]
    assert row["steps"] == 4 and row["peak_mb"] >= 0
    assert all(row[k] > 0 for k in ("forward_s", "reverse_s", "jvp_s"))
    assert row["reverse_ratio"] == pytest.approx(row["reverse_s"] / row["forward_s"])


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


def test_small_n_parsers_and_ndspmhd_files(tmp_path):
    """The parts of benchmarks.small_n that need no ndspmhd binary: the two timing parsers,
    the reader of ndspmhd's dumps (a file written here in its record layout), the input
    values taken from the spmhd scene and the .shk file."""
    import numpy as np

    from benchmarks import small_n
    from spmhd_jax import setups

    out = ("spmhd: shocktube with 900 particles in 1D to t = 0.1\n"
           "spmhd: 852 steps in 3.5 s: first chunk (50 steps, incl. compiling) 1.11 s; then 802 steps in 1.15 s, "
           "1598 ns per particle-step\n")
    row = small_n.parse_spmhd_output(out)
    assert (row["particles"], row["ndim"], row["steps"], row["first_chunk_steps"], row["rest_steps"]) == \
        (900, 1, 852, 50, 802)
    assert (row["run_s"], row["first_chunk_s"], row["rest_s"], row["ns_per_particle_step"]) == (3.5, 1.11, 1.15, 1598)
    one = small_n.parse_spmhd_output(out.split("; then")[0] + "\n")
    assert one["steps"] == 852 and one["rest_steps"] is None and one["ns_per_particle_step"] is None
    with pytest.raises(ValueError, match="first chunk"):
        small_n.parse_spmhd_output(out.splitlines()[0])

    log = (" t =       0.1000 dtcourant =  2.506E-04\n"
           "| t =  0.100     | step =      428 | npart =     457 | nghost =     4 |bw_00001.dat\n"
           " Total cpu time : 1.1175E-01s   Average time per step :     0.0026s\n")
    nd = small_n.parse_ndspmhd_output(log)
    assert (nd["steps"], nd["particles"], nd["time"], nd["loop_cpu_s"]) == (428, 457, 0.1, 0.11175)
    assert nd["ns_per_particle_step"] == pytest.approx(1e9 * 0.11175 / (428 * 457))
    with pytest.raises(ValueError, match="Total cpu time"):
        small_n.parse_ndspmhd_output(log.splitlines()[1])

    # a 1D MHD dump: header, then x, v (3), h, rho, u, m, alpha (3), B (3), then an int column
    n = 5
    rng = np.random.default_rng(1)
    cols = [rng.random(n) for _ in range(1 + 3 + 4 + 3 + 3)]
    head = (np.array([0.1]).tobytes() + np.array([n, n], "<i4").tobytes() + np.array([5 / 3, 1.2]).tobytes()
            + np.array([1, 3, 24, 2, 2], "<i4").tobytes() + np.array([-0.5, 0.5]).tobytes())
    recs = [head] + [c.astype("<f8").tobytes() for c in cols] + [np.arange(n, dtype="<i4").tobytes()]
    dump = tmp_path / "bw_00001.dat"
    dump.write_bytes(b"".join(np.array([len(r)], "<i4").tobytes() + r + np.array([len(r)], "<i4").tobytes()
                              for r in recs))
    d = small_n.read_ndspmhd_dump(dump)
    assert d["time"] == 0.1 and d["npart"] == n
    np.testing.assert_array_equal(d["x"], cols[0])
    np.testing.assert_array_equal(d["v"], np.stack(cols[1:4]))
    np.testing.assert_array_equal(d["rho"], cols[5])
    np.testing.assert_array_equal(d["B"], np.stack(cols[11:14]))
    dump.write_bytes(dump.read_bytes()[:-2])
    with pytest.raises(ValueError, match="Fortran unformatted"):
        small_n.read_ndspmhd_dump(dump)

    scene = setups.make_scene("shocktube", preset="brio-wu", nx=40)
    values = small_n.ndspmhd_settings(scene)
    assert set(values) == set(small_n.ND_KEYS)
    assert values["psep"] == pytest.approx(0.5 / 40) and values["gamma"] == pytest.approx(5 / 3)
    assert values["tmax"] == 0.1 and values["hfact"] == 1.2 and values["idivbzero"] == 2
    text = small_n.set_input_values("   psep =   0.010    ! spacing\n   tmax = 1.0 ! end\n",
                                    dict(psep=0.00125, tmax=0.1))
    assert text == "   psep =   0.00125    ! spacing\n   tmax = 0.1 ! end\n"
    with pytest.raises(ValueError, match="'gamma'"):
        small_n.set_input_values(text, dict(gamma=2.0))
    shk = [list(map(float, line.split())) for line in small_n.shk_file(scene.meta["left"], scene.meta["right"])
           .splitlines()]
    assert shk == [[1.0, 0.125], [1.0, 0.1], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.75], [1.0, -1.0], [0.0, 0.0]]
    with pytest.raises(ValueError, match="1D tubes"):
        small_n.ndspmhd_settings(setups.make_scene("shocktube", preset="brio-wu", nx=8, ndim=2))


@pytest.mark.slow
def test_small_n_profile_phases(results, capsys):
    """The profile of a small warm-cache run finds every phase it names (slow: two CLI
    processes, about 20-40 s on 2 shared cores)."""
    from benchmarks import small_n

    assert small_n.main(["--profile", "--rounds", "1", "--nx", "20"]) == 0
    assert "the other chunks, run" in capsys.readouterr().out
    res = json.loads((results / "small_n_profile.json").read_text())
    phases = res["median"]
    for name in ("import jax", "integrate.prepare: neighbour list, density, first rates (trace, compile/load, run)",
                 "the chunk program (trace, lower, compile/load)", "first chunk, run",
                 "figure: draw and save the picture"):
        assert phases[name]["wall_s"] > 0, name
    (run,) = res["runs"]
    assert sum(p["wall_s"] for p in phases.values()) == pytest.approx(run["process_wall_s"], rel=0.05)
    chunk = run["events"]["the chunk program (trace, lower, compile/load)"]
    assert chunk["backend_compile_duration_count"] >= 1 and chunk["jaxpr_trace_duration_count"] >= 1
