"""The batched world split over threads (sim_bridge.world.parallel): the same numbers as one thread, bit for bit.

Ranges of worlds run at once, each by the same compiled passes and numpy calls on its own rows, the generator's
draws staying in the calling thread; so a batch stepped on 2 or 3 threads must give every array one thread gives."""

import numpy as np
import pytest

from sim_bridge.world import World, load_scenario
from sim_bridge.world.compiled import AVAILABLE
from sim_bridge.world.parallel import MIN_WORLDS_PER_THREAD, over_worlds, world_ranges


@pytest.mark.parametrize("n_worlds, threads", [(1, 2), (127, 2), (128, 2), (1000, 2), (1001, 3), (200, 8)])
def test_the_ranges_cover_every_world_once_in_order(n_worlds, threads):
    ranges = world_ranges(n_worlds, threads)
    assert [w for r in ranges for w in range(r.start, r.stop)] == list(range(n_worlds))
    assert len(ranges) <= threads and (len(ranges) == 1 or all(
        r.stop - r.start >= MIN_WORLDS_PER_THREAD for r in ranges))


def test_an_error_in_a_range_on_the_pool_is_raised_to_the_caller():
    def work(rows):
        if rows.start > 0:
            raise ArithmeticError(f"range {rows}")

    with pytest.raises(ArithmeticError, match="range"):
        over_worlds(work, 4 * MIN_WORLDS_PER_THREAD, 2)


def _history(threads: int, n_uavs: int, steps: int = 40) -> list[np.ndarray]:
    s = load_scenario(overrides={"uav.count": n_uavs})
    world = World(s, n_worlds=3 * MIN_WORLDS_PER_THREAD + 5, seed=7, threads=threads)
    moves = np.random.default_rng(1).choice([-20.0, 0.0, 20.0], size=(8, world.n_worlds, n_uavs, 3))
    out = []
    for t in range(steps):
        m = world.step(world.uav_pos_m + moves[t % 8])
        link = world.link
        out += [link.served_by.copy(), link.sinr.copy(), link.rate_bps.copy(), link.served_count.copy(), m.jain.copy(),
                m.outage.copy(), m.energy_j.copy(),
                world.user_xy_m.copy(), world.uav_pos_m.copy(), m.ee_bpj.copy(), m.bits.copy()]
    return out


@pytest.mark.skipif(not AVAILABLE, reason="numba is not installed (extra 'fast'): no compiled path to split")
@pytest.mark.parametrize("n_uavs", [6, 12])
def test_a_batch_on_two_or_three_threads_steps_as_on_one_bit_for_bit(n_uavs):
    one = _history(1, n_uavs)
    for threads in (2, 3):
        assert all(np.array_equal(a, b) for a, b in zip(one, _history(threads, n_uavs), strict=True)), threads


def test_threads_must_be_a_positive_integer():
    with pytest.raises(ValueError, match="threads must be a positive integer"):
        World(n_worlds=2, threads=0)
