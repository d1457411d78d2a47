"""``bf check-equivariance`` passes on a random network, ``--json`` parses, bad input is one line."""

import json

import pytest

from cli.main import main

FAST = ["--transforms", "1", "--candidates", "1", "--steps", "1", "--reference-tasks", "1"]


def run(args, capsys):
    code = 0
    try:
        main(["check-equivariance", *args])
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_passes_on_a_random_network_and_json_parses(capsys):
    code, out, err = run([*FAST, "--json"], capsys)
    assert code == 0, err
    report = json.loads(out)
    assert report["passed"] is True
    assert {(c["name"], c["dtype"]) for c in report["checks"]} >= {
        ("canonical_map", "float64"), ("velocity_guided", "float32"), ("plan_guided", "float64"),
        ("torch_vs_bfref", "float32")}
    for c in report["checks"]:
        assert set(c) == {"name", "dtype", "max_error", "tolerance"}
        assert 0 <= c["max_error"] <= c["tolerance"]


def test_table_output_names_every_check(capsys):
    code, out, _ = run([*FAST, "--scenes", "fixtures/scenes/demo.json", "--seed", "3"], capsys)
    assert code == 0
    for name in ("canonical_map", "velocity_unguided", "plan_guided", "torch_vs_bfref"):
        assert name in out


@pytest.mark.parametrize("args,msg", [(["--scenes", "no/such/scene.json"], "scene file not found"),
                                      (["--checkpoint", "no/such.ckpt"], "")])
def test_bad_input_is_a_one_line_error(args, msg, capsys):
    code, out, err = run([*FAST, *args], capsys)
    assert code == 2 and err.startswith("bf: error:") and msg in err
    assert len(err.strip().splitlines()) == 1
