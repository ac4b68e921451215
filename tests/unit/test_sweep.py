import csv
import json

import numpy as np
import pytest

from policies.evaluation.evaluate import main as uav_eval
from policies.evaluation.figures import main as figures_main
from policies.evaluation.grid import main as sweep_main
from policies.evaluation.grid import summarise

TINY = ["--episodes", "4", "--steps", "15", "--batch", "3", "--seed", "5", "--no-progress"]


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    out = tmp_path_factory.mktemp("grid")
    assert sweep_main(["--policy", "mad-ddqn,random,hover", "--uavs", "2,4", *TINY, "--out", str(out)]) == 0
    return out


def test_a_tiny_grid_writes_well_formed_csv_and_json(grid):
    with open(grid / "results.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["policy"], r["uavs"]) for r in rows] == [
        ("mad-ddqn", "2"), ("random", "2"), ("hover", "2"), ("mad-ddqn", "4"), ("random", "4"), ("hover", "4")]
    for r in rows:
        for m in ("ee_bpj", "outage", "energy_j"):
            assert float(r[f"{m}_mean"]) > 0 and np.isfinite(float(r[f"{m}_ci95"]))
            assert np.isfinite(float(r[f"{m}_ratio"]))
    assert float(rows[0]["ee_bpj_ratio"]) == 1.0
    result = json.loads((grid / "results.json").read_text())
    meta = result["meta"]
    assert len(meta["commit"]) == 40 and meta["versions"]["numpy"] == np.__version__
    assert meta["seed"] == 5 and len(meta["world_seeds"]) == 2  # 4 episodes in batches of 3


def test_a_stopped_grid_resumes_by_cell(grid, capsys):
    cell = grid / "cells" / "random_n4.json"
    first = json.loads(cell.read_text())["per_episode"]
    kept = (grid / "cells" / "hover_n2.json").stat().st_mtime_ns
    cell.unlink()
    capsys.readouterr()
    assert sweep_main(["--policy", "mad-ddqn,random,hover", "--uavs", "2,4", *TINY, "--out", str(grid)]) == 0
    assert json.loads(cell.read_text())["per_episode"] == first  # the same worlds and draws again
    assert (grid / "cells" / "hover_n2.json").stat().st_mtime_ns == kept


def test_every_policy_meets_the_same_worlds(grid):
    a = json.loads((grid / "cells" / "hover_n2.json").read_text())
    b = json.loads((grid / "cells" / "random_n2.json").read_text())
    # Hovering in place spends the same energy whatever the world; the worlds themselves differ per episode.
    assert np.allclose(a["per_episode"]["energy_j"], a["per_episode"]["energy_j"][0])
    assert a["per_episode"]["ee_bpj"] != b["per_episode"]["ee_bpj"]


def test_paired_ratio_of_an_exact_multiple_has_no_width():
    m = {"ee_bpj": [1.0, 2.0, 3.0], "outage": [0.5, 0.4, 0.3], "energy_j": [1.0, 1.0, 2.0],
         "mean_step_ee_bpj": [1.0, 2.0, 3.0]}
    cells = [{"policy": "mad-ddqn", "uavs": 2, "episodes": 3, "steps": 1, "seed": 0, "per_episode": m},
             {"policy": "x", "uavs": 2, "episodes": 3, "steps": 1, "seed": 0,
              "per_episode": {k: [2 * v for v in vs] for k, vs in m.items()}}]
    row = summarise(cells)[1]
    assert row["ee_bpj_ratio"] == pytest.approx(2.0) and row["ee_bpj_ratio_ci95"] == pytest.approx(0.0)
    assert row["ee_bpj_ci95"] > 0


def test_uav_eval_with_a_list_delegates_to_the_grid(tmp_path):
    assert uav_eval(["--policy", "random,hover", "--uavs", "2", *TINY, "--out", str(tmp_path)]) == 0
    assert (tmp_path / "results.csv").is_file() and (tmp_path / "cells" / "hover_n2.json").is_file()


def test_a_policy_without_a_checkpoint_for_a_size_is_skipped_with_a_note(tmp_path, caplog):
    assert sweep_main(["--policy", "mad-ddqn,random", "--uavs", "3", *TINY, "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "results.json").read_text())
    assert [(s["policy"], s["uavs"]) for s in result["skipped"]] == [("mad-ddqn", 3)]
    assert "no shipped mad_ddqn policy for 3 UAVs" in result["skipped"][0]["reason"]
    assert [r["policy"] for r in result["rows"]] == ["random"] and result["rows"][0]["ee_bpj_ratio"] is None


def test_unknown_policies_and_sizes_are_refused_by_name(tmp_path, capsys):
    assert sweep_main(["--policy", "random,bogus", "--uavs", "2", "--out", str(tmp_path)]) == 2
    assert "unknown policy 'bogus'" in capsys.readouterr().err
    assert sweep_main(["--policy", "random", "--uavs", "2,x"]) == 2
    assert "--uavs takes comma-separated integers" in capsys.readouterr().err


def test_figures_render_from_a_tiny_grid(grid, tmp_path):
    assert figures_main([str(grid), "--out", str(tmp_path)]) == 0
    for name in ("fig3.png", "fig4.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert figures_main([str(tmp_path / "none")]) == 2


def test_a_cell_is_run_again_when_its_policy_file_changed(tmp_path, caplog):
    import shutil

    from policies.checkpoint import shipped_policy_path

    caplog.set_level("INFO")
    policy = tmp_path / "p.safetensors"
    shutil.copy(shipped_policy_path(2), policy)
    args = ["--policy", str(policy), "--uavs", "2", *TINY, "--out", str(tmp_path / "g")]
    assert sweep_main(args) == 0
    assert sweep_main(args) == 0 and "0 cells to run" in caplog.text
    caplog.clear()
    shutil.copy(shipped_policy_path(2, "mad_ddqn_letter"), policy)  # other metadata: another file
    assert sweep_main(args) == 0 and "1 cells to run" in caplog.text and "another policy file" in caplog.text


def test_a_sizes_cells_run_together_give_each_cells_numbers_alone():
    """run_cells steps a fleet size's policies on the same worlds at once, their users moved once: each cell's
    per-episode metrics equal the cell run alone (k-means reads the users; MADDPG moves by targets)."""
    from policies.evaluation.grid import run_cell, run_cells
    from sim_bridge.world import load_scenario

    names = ["kmeans", "random", "mad-ddqn", "maddpg", "climb"]
    scenario = load_scenario(overrides={"uav.count": 4})
    together = run_cells(names, scenario, episodes=5, steps=60, seed=2, batch=3)
    for name, cell in zip(names, together, strict=True):
        alone = run_cell(name, scenario, episodes=5, steps=60, seed=2, batch=3)
        assert cell["policy"] == name and cell["per_episode"] == alone["per_episode"], name


def test_shared_users_refuse_other_worlds_and_a_follower_stepping_first():
    from sim_bridge.world import World, load_scenario

    s = load_scenario(overrides={"uav.count": 3})
    leader, follower, other = World(s, n_worlds=2, seed=1), World(s, n_worlds=2, seed=1), World(s, n_worlds=2, seed=2)
    with pytest.raises(ValueError, match="same users at the same step"):
        other.share_users(leader)
    follower.share_users(leader)
    pos = follower.uav_pos_m.copy()
    with pytest.raises(RuntimeError, match="must step before this one"):
        follower.step(follower.uav_pos_m + 20.0)
    assert np.array_equal(follower.uav_pos_m, pos) and follower.steps == 0  # refused before anything moved
    leader.step(leader.uav_pos_m)
    follower.step(follower.uav_pos_m)
    alone = World(s, n_worlds=2, seed=1)
    alone.step(alone.uav_pos_m)
    assert np.array_equal(follower.link.rate_bps, alone.link.rate_bps)
    follower.reset(1)  # a reset ends the sharing: its own users again
    assert follower._user_feat is not leader._user_feat
