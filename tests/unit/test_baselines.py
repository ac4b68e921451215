"""Baselines through the policy interface: the grid reaches its own cell and hovers, climb reaches the top, uav-eval
runs them, bad names and altitudes are refused by name."""

import numpy as np
import pytest

from policies.baselines import BASELINES, ClimbPolicy, GridPolicy, grid_shape, make_baseline
from policies.baselines.grid import grid_cells_m
from policies.env import BatchedFleetEnv
from policies.evaluation.evaluate import evaluate, main
from policies.mdp import ACTION_NAMES

HOVER = ACTION_NAMES.index("hover")


@pytest.mark.parametrize(("n", "shape"), [(1, (1, 1)), (2, (1, 2)), (4, (2, 2)), (5, (2, 3)), (6, (2, 3)),
                                           (8, (2, 4)), (10, (3, 4)), (12, (3, 4))])
def test_grid_shape_is_the_most_square_layout_that_holds_the_fleet(n, shape):
    assert grid_shape(n) == shape


def test_grid_cells_are_distinct_inside_the_bounds_for_every_fleet_size(scenario):
    env = BatchedFleetEnv(scenario)
    for n in range(1, 13):
        cells = grid_cells_m(env.spec, n, 300.0)
        assert cells.shape == (n, 3) and len({tuple(c) for c in cells}) == n
        assert (cells[:, 0] > 50).all() and (cells[:, 0] < 950).all() and (cells[:, 2] == 300).all()


def test_each_uav_of_the_grid_flies_to_its_own_cell_then_hovers(scenario):
    env = BatchedFleetEnv(scenario, n_worlds=3, seed=4, uav__count=6)
    grid = GridPolicy(env.spec, altitude_m=330.0)
    obs = env.reset(4)
    for _ in range(120):  # the farthest cell is 900 m and 120 m of climb away: 45 + 8 moves
        obs, *_ = env.step(grid.act(obs))
    cells = grid_cells_m(env.spec, 6, 330.0)
    err = np.abs(env.world.uav_pos_m - cells)  # agent j is at cell j in every world
    assert (err[..., :2] <= 10.0 + 1e-6).all() and (err[..., 2] <= 7.5 + 1e-6).all()
    assert (grid.act(obs) == HOVER).all()


def test_climb_goes_to_the_top_altitude_and_hovers_there(scenario):
    env = BatchedFleetEnv(scenario, n_worlds=2, seed=1, uav__count=3)
    obs = env.reset(1)
    policy = ClimbPolicy()
    start_xy = env.world.uav_pos_m[..., :2].copy()
    for _ in range(20):  # 190 m at 15 m a step
        obs, *_ = env.step(policy.act(obs))
    assert np.allclose(env.world.uav_pos_m[..., 2], scenario.uav.h_max_m)
    assert np.allclose(env.world.uav_pos_m[..., :2], start_xy)
    assert (policy.act(obs) == HOVER).all()


def test_every_baseline_acts_through_the_batched_interface(scenario):
    env = BatchedFleetEnv(scenario, n_worlds=4, seed=2, uav__count=4)
    obs = env.reset(2)
    for name in BASELINES:
        actions = make_baseline(name, seed=3, spec=env.spec).act(obs)
        assert actions.shape == (4, 4) and actions.dtype.kind == "i"
        assert ((actions >= 0) & (actions < len(ACTION_NAMES))).all()


def test_the_grid_covers_more_than_random_on_a_fixed_seed(scenario):
    sc = scenario.with_overrides({"uav.count": 4})
    grid = evaluate(make_baseline("grid", spec=BatchedFleetEnv(sc).spec), sc, episodes=8, steps=400, seed=5)
    rnd = evaluate(make_baseline("random", seed=5), sc, episodes=8, steps=400, seed=5)
    assert grid["ee_bpj"] > 1.5 * rnd["ee_bpj"] and grid["outage"] < rnd["outage"]


def test_unknown_baselines_and_altitudes_outside_the_bounds_are_refused_by_name(scenario):
    with pytest.raises(ValueError, match="unknown baseline 'kmeans'; choose from random, hover, climb, grid"):
        make_baseline("kmeans")
    with pytest.raises(ValueError, match=r"altitude_m must lie in the altitude bounds 210..400 m, got 500"):
        GridPolicy(BatchedFleetEnv(scenario).spec, altitude_m=500)
    with pytest.raises(ValueError, match="takes no options"):
        make_baseline("climb", altitude_m=300)


def test_uav_eval_runs_the_grid_and_climb_baselines(tmp_path, capsys):
    for name in ("grid", "climb"):
        out = tmp_path / f"{name}.json"
        assert main(["--policy", name, "--uavs", "2", "--episodes", "2", "--steps", "5", "--json", str(out)]) == 0
        assert f"policy {name}: 2 UAVs" in capsys.readouterr().out and out.is_file()
    assert main(["--policy", "grid", "--grid-altitude", "100", "--uavs", "2", "--episodes", "1", "--steps", "1"]) == 2
    assert "altitude_m must lie in the altitude bounds" in capsys.readouterr().err
