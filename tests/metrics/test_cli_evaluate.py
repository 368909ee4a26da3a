from __future__ import annotations

import json
import math
import pickle
import sys

import numpy as np
import pytest

from lightproto.cli import main
from lightproto.metrics import evaluate
from lightproto.metrics.report import TABLE_COLUMNS

from .casefiles import assert_close_nan, case_records, get_case


def _write_dir(tmp_path, records, name="results"):
    d = tmp_path / name
    d.mkdir()
    for i, rec in enumerate(records):  # plain pickles, as other tools write them
        with open(d / f"results_{i:05d}.pkl", "wb") as f:
            pickle.dump(rec, f)
    return d


@pytest.fixture()
def fp_only(tmp_path):
    # edge_fp_only_class: NaN IoU APs for mug, so the JSON must carry NaN
    records = case_records(get_case("unidp", "edge_fp_only_class"))
    return _write_dir(tmp_path, records), records


@pytest.mark.parametrize("protocol", ["unidp", "lapose"])
def test_cli_json_is_exactly_to_dict(fp_only, capsys, protocol):
    folder, records = fp_only
    assert main(["evaluate", "--results", str(folder), "--protocol", protocol, "--format", "json"]) == 0
    out = capsys.readouterr().out
    got = json.loads(out)
    expected = evaluate(records, protocol).to_dict()
    assert list(got) == list(expected) == ["scale_agnostic", "absolute"]
    for fam in expected:
        assert list(got[fam]["mean"]) == list(expected[fam]["mean"])
        assert_close_nan(list(got[fam]["mean"].values()), np.array(list(expected[fam]["mean"].values())), tol=0)
        for cat, vals in expected[fam]["per_class"].items():
            assert list(got[fam]["per_class"][cat]) == list(vals)
            assert_close_nan(list(got[fam]["per_class"][cat].values()), np.array(list(vals.values())), tol=0)
    assert "NaN" in out and math.isnan(got["absolute"]["mean"]["IoU50"])
    # the numbers are the official evaluator's
    ref = get_case(protocol, "edge_fp_only_class")["expected"]["scale_agnostic"]["mean_percent"]
    assert_close_nan(got["scale_agnostic"]["mean"]["5deg0.2d"], ref["5deg0.2d"])


def test_cli_table_and_markdown(fp_only, capsys):
    folder, records = fp_only
    assert main(["evaluate", "--results", str(folder)]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    n_gt = sum(len(r["gt_class_ids"]) for r in records)
    n_pred = sum(len(r["pred_class_ids"]) for r in records)
    assert lines[0] == f"protocol unidp: {len(records)} images, {n_gt} gt objects, {n_pred} predictions"
    sa = next(line for line in lines if "NIoU25" in line).split()
    ab = next(line for line in lines if "IoU50" in line and "NIoU" not in line).split()
    assert sa == list(TABLE_COLUMNS["scale_agnostic"]) and ab == list(TABLE_COLUMNS["absolute"])
    assert text.index("NIoU25") < text.index("IoU50  ") < text.index("category")
    assert main(["evaluate", "--results", str(folder), "--format", "markdown", "--protocol", "lapose"]) == 0
    md = capsys.readouterr().out
    assert md.startswith("**protocol lapose") and "| mean |" in md and "### absolute, per category" in md


def test_cli_reads_one_pickle_of_a_list(tmp_path, capsys):
    records = case_records(get_case("unidp", "random_01"))
    path = tmp_path / "pred_result.pkl"
    with open(path, "wb") as f:
        pickle.dump(records, f)
    assert main(["evaluate", "--results", str(path), "--format", "json"]) == 0
    got = json.loads(capsys.readouterr().out)
    ref = get_case("unidp", "random_01")["expected"]["absolute"]["mean_percent"]
    for name, value in ref.items():
        assert_close_nan(got["absolute"]["mean"][name], value)


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["evaluate", "--results", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "missing" in err and "Traceback" not in err
    # a record the metrics refuse (RT last row) -> InputError -> exit 2
    records = case_records(get_case("unidp", "random_01"))
    records[2]["pred_RTs"][0, 3, 0] = 0.5
    folder = _write_dir(tmp_path, records)
    assert main(["evaluate", "--results", str(folder)]) == 2
    assert "last row" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:  # a source is required
        main(["evaluate"])
    assert exc.value.code == 2


def test_cli_plots(fp_only, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    folder, _ = fp_only
    out = tmp_path / "plots"
    assert main(["evaluate", "--results", str(folder), "--plots", str(out), "--format", "json"]) == 0
    captured = capsys.readouterr()
    json.loads(captured.out)  # stdout stays pure JSON; the plot paths go to stderr
    files = sorted(p.name for p in out.iterdir())
    assert files == ["unidp_absolute_ap_curves.png", "unidp_scale_agnostic_ap_curves.png"]
    for name in files:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in captured.err


def test_cli_plots_without_matplotlib(fp_only, tmp_path, capsys, monkeypatch):
    folder, _ = fp_only
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # makes `import matplotlib...` raise ImportError
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    assert main(["evaluate", "--results", str(folder), "--plots", str(tmp_path / "p")]) == 2
    captured = capsys.readouterr()
    assert "pip install" in captured.err and "lightproto[plots]" in captured.err
    assert captured.out == ""  # fails before printing a table
    assert not (tmp_path / "p").exists()
