"""Issue 25's fold: one task-space class per robot, for the planners and the trainer."""

import pytest

import bflightning.training.spaces
from bflightning import spaces, training
from bflightning.spaces import JointSpace, PlanarSpace, space_from_config, space_from_dict


def test_the_trainer_names_are_the_one_classes():
    assert training.PlanarSpace is PlanarSpace and training.JointSpace is JointSpace
    assert bflightning.training.spaces.JointSpace is spaces.joint.JointSpace


@pytest.mark.parametrize("space, trainer", [
    (PlanarSpace(reflect=False, map_mode="global", waypoint_patch=3), {"reflect", "map_mode"}),
    (JointSpace(margin=0.01, waypoint_features=True), {"margin", "waypoint_features"}),
])
def test_planner_file_keeps_only_the_planner_fields(space, trainer):
    d = space.to_dict()
    assert not trainer & set(d) and space_from_dict(d) == space.planner_space
    assert space.planner_space.to_dict() == d and space != space.planner_space
    assert hash(space) != hash(space.planner_space) or space == space.planner_space


@pytest.mark.parametrize("path", ["bflightning.training.spaces.JointSpace",
                                  "bflightning.training.JointSpace",
                                  "bflightning.spaces.joint.JointSpace"])
def test_every_class_path_reads_back(path):
    space = JointSpace(margin=0.02, condition_on_limits=True)
    back = space_from_config({"class_path": path, "init_args": space.config()["init_args"]})
    assert back == space


def test_config_keeps_the_old_keys_and_a_bad_setting_is_one_line():
    assert set(PlanarSpace().config()["init_args"]) == {
        "canonicalize", "map_channels", "map_size", "map_resolution", "map_mode", "map_features",
        "reflect", "waypoint_patch", "patch_spacing"}
    with pytest.raises(ValueError, match="map_mode must be one of"):
        PlanarSpace(map_mode="nope")
    with pytest.raises(ValueError, match="unknown task space"):
        space_from_config({"class_path": "os.System"})
