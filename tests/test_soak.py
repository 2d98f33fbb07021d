"""A long run (``-m slow``): the 2D Orszag-Tang vortex at 64² to t = 5 with a snapshot
every 0.5.  Its resident memory stays flat across the chunks (no more than 5 % above
its level after the first chunk, which holds the compiled programs) and its total
energy (kinetic, thermal, magnetic and ψ) stays within 2 % of the start (the damping of
the cleaning removes ψ energy, a small loss).  The figures are in docs/faults.md."""
import os

import numpy as np
import pytest

from spmhd_jax import diagnostics, driver, io, setups

T_END, EVERY = 5.0, 0.5


def _resident_bytes() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


class Resident(driver.Hook):
    """The resident set (bytes) and the time after each chunk; ``e0``: the total energy
    at the start."""

    keeps_carry = False

    def init(self, carry, scene):
        self.rows, self.e0 = [], diagnostics.summary(carry, scene)["E_tot"]

    def after_chunk(self, carry, scene):
        self.rows.append((float(carry.state.time), _resident_bytes()))
        return carry


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="reads the resident set from /proc")
def test_orszag_tang_to_t5_memory_flat_and_energy_bounded(tmp_path):
    scene = setups.make_scene("orszag-tang", ndim=2, nx=64)
    watch = Resident()
    times = [EVERY * k for k in range(1, int(T_END / EVERY))]
    result = driver.run(scene, T_END, snapshot_times=times, out_dir=tmp_path, hooks=[watch])
    assert float(result.state.time) == T_END
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == [f"snap_{i:05d}.npz" for i in range(len(times) + 1)] + ["snap_final.npz"]
    for name, t in zip(names, [0.0, *times, T_END]):
        assert io.load_snapshot(tmp_path / name)["time"] == pytest.approx(t, abs=1e-12)
    rss = np.array([r for _, r in watch.rows], dtype=float)
    growth = rss[1:].max() / rss[0] - 1.0
    energy = np.array([row["E_tot"] for row in result.history]) / watch.e0
    drift = np.max(np.abs(energy - 1.0))
    print(f"soak: {int(result.carry.n_steps)} steps, {len(watch.rows)} chunks, {result.wall_time:.0f} s; "
          f"resident {rss[0] / 1e6:.0f} MB after the first chunk, at most {rss.max() / 1e6:.0f} MB "
          f"(+{100 * growth:.2f} %), at the end {rss[-1] / 1e6:.0f} MB; "
          f"max |E_tot/E_tot(0) - 1| = {drift:.3g}, at the end {energy[-1] - 1:.3g}")
    at = [next(r for t_, r in watch.rows if t_ >= t - 1e-12) for t in [*times, T_END]]
    print("soak: resident MB at t = 0.5, 1, ..., 5: " + ", ".join(f"{r / 1e6:.0f}" for r in at))
    assert growth <= 0.05
    assert drift <= 0.02
