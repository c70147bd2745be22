"""A Clover .txt map cannot name its ArUco dictionary: the node's `vision.dictionary` says it, and the
simulated camera of a dry run must print the same markers, or the node sees none."""

from dataclasses import replace
from pathlib import Path

import clover_stsmc
from clover_stsmc.config import Config
from clover_stsmc.node.mission import Mission
from clover_stsmc.node.run import lockstep
from sitl.scenario import Scenario

MAPS = Path(clover_stsmc.__file__).parent / "maps"
# longer than the 10 s PX4's local position may stand in for the camera after arming (node/pose.py)
HOVER = Mission(trajectory="hover", altitude_m=1.5, duration_s=8.0)


def fly(tmp_path, dictionary):
    cfg = Config()
    cfg = replace(cfg, node=replace(cfg.node, pose="aruco"),
                  vision=replace(cfg.vision, map=str(MAPS / "cmit.txt"), dictionary=dictionary))
    return lockstep(cfg, HOVER, tmp_path / f"{dictionary}.csv", scenario=Scenario())


def test_a_txt_maps_dictionary_reaches_the_simulated_camera(tmp_path):
    r = fly(tmp_path, "DICT_5X5_250")
    assert r.exit_code == 0, (r.state, r.reason)
    assert r.rms_error_m < 0.05  # it flew on the camera: the markers were found in that dictionary
