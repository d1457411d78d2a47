"""benchmarks/table2d_report.py turns the JSON of benchmarks/table2d.sh into the tables and the
target verdicts of docs/results.md (checked on made-up rows)."""

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _report():
    spec = importlib.util.spec_from_file_location(
        "table2d_report", ROOT / "benchmarks" / "table2d_report.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _row(method, steps, split, vr):
    return {
        "method": method,
        "steps": steps,
        "split": split,
        "success_rate": 50.0,
        "valid_rate": vr,
        "collision_intensity": 10.0,
        "path_length": 1.5,
        "diversity": 0.1,
        "time_s": 0.1,
        "success_rate_ci": [40.0, 60.0],
        "valid_rate_ci": [vr - 1, vr + 1],
        "collision_intensity_ci": [9.0, 11.0],
        "tasks": 100,
        "scenes": 10,
    }


def test_report_tables_and_verdicts(tmp_path, capsys):
    vrs = {("bridgeflow", 2): 10.0, ("bridgeflow", 5): 12.0, ("flowmp", 5): 11.0, ("mpd", 15): 8.0}
    for (m, k), v in vrs.items():
        for split in ("train", "unseen", "se2"):
            f = tmp_path / f"{m}-{split}.json"
            old = json.loads(f.read_text()) if f.exists() else []
            drop = 5.0 if (split == "se2" and m != "bridgeflow") else 0.0
            f.write_text(json.dumps(old + [_row(m, k, split, v - drop)]))
    (tmp_path / "omega-1.json").write_text(json.dumps([_row("bridgeflow", 2, "unseen", 9.0)]))
    assert _report().main([str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| bridgeflow | 2 | train | 50 [40, 60] | 10.00 [9.00, 11.00]" in out
    # VR@2 10 < FlowMP@5 11 (missed), >= MPD@15 8 (met); VR@5 12 < 1.5 x 8 = 12.00 is not missed
    assert "BridgeFlow VR@2 10.00 >= FlowMP VR@5 11.00: missed; >= MPD VR@15 8.00: met" in out
    assert "= 12.00: met" in out
    assert "se2 vs train, bridgeflow@2: 10.00 -> 10.00 (0.00 pp), within 1 pp: met" in out
    assert "se2 vs train, mpd@15: 8.00 -> 3.00 (-5.00 pp), drops" in out
    assert "| 1 | 50 | 9.00 [8.00, 10.00] | 10.00 |" in out


def test_report_without_results_is_one_line_error(tmp_path, capsys):
    assert _report().main([str(tmp_path)]) == 1
    assert "no results" in capsys.readouterr().err


def test_recipe_table_and_targets_per_seed(tmp_path, capsys):
    d = tmp_path / "recipe"
    d.mkdir()
    vrs = {("bridgeflow", 2): 55.0, ("bridgeflow", 5): 62.0, ("flowmp", 5): 20.0,
           ("mpd", 15): 54.5}
    for seed in (0, 1):
        for (m, k), v in vrs.items():
            f = d / f"recipe-{m}-s{seed}-train.json"
            old = json.loads(f.read_text()) if f.exists() else []
            f.write_text(json.dumps(old + [_row(m, k, "train", v - seed)]))
    assert _report().main([str(tmp_path)]) == 0  # recipe rows only: no main table needed
    out = capsys.readouterr().out
    assert "| bridgeflow s1 | 5 | train | 50 [40, 60] | 61.00 [60.00, 62.00]" in out
    # seed 0: 62 >= 60 met, SR 50 < 95 missed, 55 / 62 = 0.89 met; apart from FlowMP (54 > 21),
    # not from MPD (54 < 55.5); seed 1: 61 met
    assert ("- seed 0, train: BridgeFlow VR@5 62.00 >= 60: met; SR@5 50 >= 95: missed; "
            "VR@2 / VR@5 = 0.89 >= 0.85: met") in out
    assert "above flowmp@5 20.00 [19.00, 21.00] with intervals apart: met" in out
    assert "above mpd@15 54.50 [53.50, 55.50] with intervals apart: missed" in out
    assert "- seed 1, train: BridgeFlow VR@5 61.00 >= 60: met" in out
    assert "seed 0, unseen: BridgeFlow rows missing" in out
