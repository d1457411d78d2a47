"""The smooth-output screen's configs (issue 33 item 1) are the 2D long run's recipe with the
lever and nothing else: the smooth prior at length 0.2 and ``output_modes`` M."""

from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
CONTROL = ROOT / "configs" / "pointmass2d-long.yaml"


@pytest.mark.parametrize("modes", [12, 16, 24])
def test_a_screen_config_is_the_control_with_the_lever(modes):
    path = ROOT / "configs" / "experiments" / f"pointmass2d-smooth-m{modes}.yaml"
    lever = yaml.safe_load(path.read_text())
    control = yaml.safe_load(CONTROL.read_text())
    args = lever["model"]["init_args"]
    assert (args.pop("prior_correlation"), args.pop("prior_length"), args.pop("output_modes")) \
        == ("smooth", 0.2, modes)
    assert control["model"]["init_args"].pop("prior_correlation") == "walk"
    assert lever["trainer"].pop("default_root_dir") == f"runs/smooth-m{modes}"
    control["trainer"].pop("default_root_dir")
    assert lever == control
    assert f"smooth2d_screen.sh data/pointmass2d-small runs/screen2d m{modes}" in path.read_text()
