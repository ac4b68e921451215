"""The launcher's children run the code of the launcher's own checkout."""

import os
from pathlib import Path

import uav_ctrl
from uav_ctrl.fleet.launch import child_env


def test_the_childrens_path_starts_with_the_folder_that_holds_this_uav_ctrl():
    first = Path(child_env()["PYTHONPATH"].split(os.pathsep)[0])
    assert (first / "uav_ctrl" / "__init__.py").resolve() == Path(uav_ctrl.__file__).resolve()
    assert (first / "sim_bridge").is_dir() and (first / "policies").is_dir()
