"""config/lab_rig.yaml: the real lab's node graph (scpi coil driver, camera_node, no simulated plant)."""

import yaml

from tentacle_core.config import CONFIG_DIR
from tentacle_lab.launcher import load_lab_config


def test_the_rig_file_runs_the_real_drivers_and_no_simulated_plant():
    lab = load_lab_config(CONFIG_DIR / "lab_rig.yaml")
    nodes = {spec.name: spec for spec in lab.nodes}
    assert {"coil_driver", "camera", "vision", "tentacle_design", "viewer"} <= set(nodes)
    assert not any(spec.executable == "sim_camera_node" for spec in lab.nodes)
    assert nodes["camera"].executable == "camera_node"
    driver = yaml.safe_load(nodes["coil_driver"].params_file.read_text())["coil_driver"]["ros__parameters"]
    assert driver["backend"] == "scpi"
    camera = yaml.safe_load(nodes["camera"].params_file.read_text())["camera"]["ros__parameters"]
    assert {"source", "fps", "loop", "exposure_us", "gain_db", "frame_id", "camera_info_file"} <= set(camera)
